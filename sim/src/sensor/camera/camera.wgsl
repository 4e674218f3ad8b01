// The camera, deferred: a shadow pass from the sun (depth only); a geometry pass that writes
// the exact class id, the metric depth and the surface (normal and material) of the nearest
// fragment of each pixel; a full-screen pass that shades each pixel once from those, the sky
// where nothing was drawn. (On llvmpipe fragments are shaded in blocks of 4 x 4 pixels, so a
// forward pass over the terrain's small triangles also shaded the lanes its triangles did not
// cover: about 27 ms of CPU a frame against 23 for shading every pixel once here; the geometry
// pass's own fragments are cheap.)
//
// The CLASS_* and MAT_* constants are not declared here: `mesh::shader_constants` prepends
// them, generated from `Class` and `mesh::material`, so the ids are defined once.
//
// Terrain vertices carry material 255: their class comes from the ground class texture at the
// fragment's world position (nearest sample), so labels never depend on which vertex is the
// provoking one. Object vertices carry their class and material, identical on the three
// vertices of every face.

struct Frame {
    view_proj: mat4x4<f32>,
    camera_from_world: mat4x4<f32>,
    world_from_camera_rot: mat4x4<f32>,
    camera_pos: vec4<f32>,
    sun_dir: vec4<f32>,
    // fx, fy, cx, cy
    intrinsics: vec4<f32>,
    // grid origin x, y, cell size, samples along x
    grid: vec4<f32>,
    // samples along y, image width, image height, unused
    grid2: vec4<f32>,
    // clip space of the sun's shadow map
    light_view_proj: mat4x4<f32>,
    // direct sun rgb; w: 1 with shadows
    sun_rgb: vec4<f32>,
    // sky light on an upward surface; w: wetness of the ground
    ambient: vec4<f32>,
    // horizon colour (and haze); w: cloud cover
    horizon: vec4<f32>,
    // zenith colour; w: vignetting
    zenith: vec4<f32>,
    // exposure and white balance gain per channel
    exposure: vec4<f32>,
};

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var ground_class: texture_2d<u32>;
@group(0) @binding(2) var shadow_map: texture_depth_2d;
@group(0) @binding(3) var shadow_sampler: sampler_comparison;

// A material's look (see `palette.rs`): a.rgb, b.rgb, c.rgb the palette and the noises'
// scales in w; d: weight and edges of c, grain base; e: grain amplitude, stones, tracks, mud;
// f.x: texture coordinates (0 ground, 1 foliage, 2 bark).
struct MaterialLook {
    a: vec4<f32>,
    b: vec4<f32>,
    c: vec4<f32>,
    d: vec4<f32>,
    e: vec4<f32>,
    f: vec4<f32>,
};

@group(0) @binding(4) var<uniform> materials: array<MaterialLook, 32>;

struct VsIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) packed: u32,
};

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) depth: f32,
    @location(3) @interpolate(flat) packed: u32,
};

@vertex
fn vs_main(v: VsIn) -> VsOut {
    var out: VsOut;
    out.clip = frame.view_proj * vec4<f32>(v.position, 1.0);
    out.world = v.position;
    out.normal = v.normal;
    out.depth = (frame.camera_from_world * vec4<f32>(v.position, 1.0)).z;
    out.packed = v.packed;
    return out;
}

// The shadow pass: depth from the sun, nothing else.
@vertex
fn vs_shadow(v: VsIn) -> @builtin(position) vec4<f32> {
    return frame.light_view_proj * vec4<f32>(v.position, 1.0);
}

// What the geometry pass writes per pixel; cleared to 0 (void, depth 0: the sky).
struct GeometryOut {
    @location(0) class_id: u32,
    // Metric depth as the bits of an f32 (R32Uint is renderable on GL ES too; R32Float is not).
    @location(1) depth: u32,
    // The surface: the normal facing the camera (octahedral, 2 x 12 bits), the material (bits
    // 24-28) and whether it is the ground (bit 31).
    @location(2) surface: u32,
};

// The G-buffer the shading pass reads.
@group(1) @binding(0) var gbuffer_depth: texture_2d<u32>;
@group(1) @binding(1) var gbuffer_surface: texture_2d<u32>;

fn pack_surface(n: vec3<f32>, material: u32, ground: bool) -> u32 {
    // Octahedral encoding of the unit normal.
    var p = n.xy / (abs(n.x) + abs(n.y) + abs(n.z));
    if n.z < 0.0 {
        let s = select(vec2<f32>(-1.0), vec2<f32>(1.0), p >= vec2<f32>(0.0));
        p = (1.0 - abs(p.yx)) * s;
    }
    let q = vec2<u32>(round(clamp(p * 0.5 + 0.5, vec2<f32>(0.0), vec2<f32>(1.0)) * 4095.0));
    return q.x | (q.y << 12u) | (min(material, 31u) << 24u) | (select(0u, 1u, ground) << 31u);
}

fn surface_normal(surface: u32) -> vec3<f32> {
    let p = vec2<f32>(f32(surface & 0xfffu), f32((surface >> 12u) & 0xfffu)) / 4095.0 * 2.0 - 1.0;
    var n = vec3<f32>(p, 1.0 - abs(p.x) - abs(p.y));
    let t = max(-n.z, 0.0);
    n.x = n.x + select(t, -t, n.x >= 0.0);
    n.y = n.y + select(t, -t, n.y >= 0.0);
    return normalize(n);
}

// ---- procedural noise ----
fn hash2(p: vec2<i32>) -> f32 {
    var h = u32(p.x) * 1664525u + u32(p.y) * 1013904223u + 374761393u;
    h = (h ^ (h >> 15u)) * 2246822519u;
    h = (h ^ (h >> 13u)) * 3266489917u;
    h = h ^ (h >> 16u);
    return f32(h & 0xffffffu) / 16777216.0;
}

fn value_noise(p: vec2<f32>) -> f32 {
    let i = vec2<i32>(floor(p));
    let f = fract(p);
    let u = f * f * (3.0 - 2.0 * f);
    let a = hash2(i);
    let b = hash2(i + vec2<i32>(1, 0));
    let c = hash2(i + vec2<i32>(0, 1));
    let d = hash2(i + vec2<i32>(1, 1));
    return mix(mix(a, b, u.x), mix(c, d, u.x), u.y);
}

// x^(2^k) by squaring (llvmpipe runs pow() as exp2(log2()) on every lane).
fn pow16(x: f32) -> f32 {
    let x2 = x * x;
    let x4 = x2 * x2;
    let x8 = x4 * x4;
    return x8 * x8;
}

fn pow5(x: f32) -> f32 {
    let x2 = x * x;
    return x2 * x2 * x;
}

fn sky_color(dir: vec3<f32>) -> vec3<f32> {
    let e = sqrt(clamp(dir.z, 0.0, 1.0));
    // The sun's disc: cos^256.
    let sun = pow16(pow16(max(dot(dir, frame.sun_dir.xyz), 0.0)));
    return mix(frame.horizon.rgb, frame.zenith.rgb, e) + 1.2 * frame.sun_rgb.rgb * sun;
}

// Exposure, white balance and the lens's vignetting at pixel `px`.
fn camera_response(color: vec3<f32>, px: vec2<f32>) -> vec3<f32> {
    let c = frame.intrinsics.zw;
    let size = frame.grid2.yz;
    let corner = max(c, size - c);
    let d = (px - c) / corner;
    let vignette = 1.0 - frame.zenith.w * clamp(0.5 * dot(d, d), 0.0, 1.0);
    return clamp(color * frame.exposure.rgb * vignette, vec3<f32>(0.0), vec3<f32>(1.0));
}

fn ground_material(class_id: u32) -> u32 {
    switch class_id {
        case CLASS_VOID: { return MAT_VOID; }
        case CLASS_ROAD: { return MAT_ROAD; }
        case CLASS_GRASS: { return MAT_GRASS; }
        case CLASS_DIRT: { return MAT_DIRT; }
        case CLASS_PUDDLE: { return MAT_PUDDLE; }
        case CLASS_RUBBLE: { return MAT_RUBBLE; }
        default: { return MAT_GRASS; }
    }
}

// How much of the sun reaches world point `w` (normal `n`): 2 x 2 filtered shadow map lookup,
// offset along the normal against acne; 1 outside the map or without shadows.
fn sun_visibility(w: vec3<f32>, n: vec3<f32>) -> f32 {
    let q = frame.light_view_proj * vec4<f32>(w + n * 0.05, 1.0);
    let uv = vec2<f32>(q.x * 0.5 + 0.5, 0.5 - q.y * 0.5);
    let lit = textureSampleCompareLevel(shadow_map, shadow_sampler, clamp(uv, vec2<f32>(0.0), vec2<f32>(1.0)), q.z);
    let inside = frame.sun_rgb.w > 0.5 && uv.x > 0.0 && uv.y > 0.0 && uv.x < 1.0 && uv.y < 1.0 && q.z < 1.0 && q.z > 0.0;
    return select(1.0, lit, inside);
}

// The geometry pass: class, depth and surface of the nearest fragment.
@fragment
fn fs_geometry(in: VsOut) -> GeometryOut {
    var class_id = in.packed & 0xffu;
    var material = (in.packed >> 8u) & 0xffu;
    let ground = material == MAT_TERRAIN;
    if ground {
        // Terrain: the class of the nearest ground sample.
        let g = vec2<f32>((in.world.x - frame.grid.x) / frame.grid.z, (in.world.y - frame.grid.y) / frame.grid.z);
        let ix = clamp(i32(floor(g.x + 0.5)), 0, i32(frame.grid.w) - 1);
        let iy = clamp(i32(floor(g.y + 0.5)), 0, i32(frame.grid2.x) - 1);
        class_id = textureLoad(ground_class, vec2<i32>(ix, iy), 0).r;
        material = ground_material(class_id);
    }
    let view = in.world - frame.camera_pos.xyz;
    var n = normalize(in.normal);
    if dot(n, view) > 0.0 {
        n = -n;
    }
    var out: GeometryOut;
    out.class_id = class_id;
    out.depth = bitcast<u32>(in.depth);
    out.surface = pack_surface(n, material, ground);
    return out;
}

// The shading of a surface point `w` (normal `n` facing the camera, seen along the unit
// `view` from the camera at optical depth `depth`, at pixel `px`): the camera's RGB.
fn shade(w: vec3<f32>, n: vec3<f32>, view: vec3<f32>, material: u32, ground: bool, depth: f32, px: vec2<f32>) -> vec3<f32> {
    let sun_dir = frame.sun_dir.xyz;
    let overcast = frame.horizon.w;
    let wetness = frame.ambient.w;

    // The material: one parameterised path for all (see `palette.rs`).
    let m = materials[min(material, 31u)];
    var q = w.xy;
    if m.f.x > 0.5 {
        q = vec2<f32>(w.x + 0.7 * w.z, w.y - 0.7 * w.z);
    }
    if m.f.x > 1.5 {
        q = vec2<f32>((w.x + w.y) * 0.7, w.z * 4.0);
    }
    let n1 = value_noise(q * m.a.w + 7.7);
    let n2 = value_noise(q * m.b.w + 3.1);
    let n3 = value_noise(q * m.c.w);
    // Stones, 3 per metre in rows offset by half a stone: each its own colour of the palette,
    // domed, with dark cracks.
    let sp = q * 3.0;
    let cell = vec2<f32>(sp.x + 0.5 * floor(sp.y), sp.y);
    let inside = fract(cell) - 0.5;
    let stone = hash2(vec2<i32>(floor(cell)));
    let crack = smoothstep(0.02, 0.12, 0.5 - max(abs(inside.x), abs(inside.y)));
    let stones = m.e.y;
    var albedo = mix(mix(m.a.rgb, m.b.rgb, mix(n1, stone, stones)), m.c.rgb, m.d.x * smoothstep(m.d.y, m.d.z, n2));
    albedo = albedo * (m.d.w + m.e.x * n3) * mix(1.0, mix(0.45, 1.0, crack), stones);
    let sn = normalize(n + vec3<f32>(inside * (1.6 * stones * crack), 0.0));
    // Tyre tracks: pairs of grooves 1.7 m apart along a slowly turning direction, in places.
    let angle = 6.2832 * value_noise(w.xy * 0.01 + 2.0);
    let d = abs(fract(dot(w.xy, vec2<f32>(-sin(angle), cos(angle))) / 1.7) - 0.5) * 1.7;
    let tracks = m.e.z * smoothstep(0.45, 0.6, n1) * (1.0 - smoothstep(0.1, 0.18, d));
    // Mud: darker, wet.
    let mud = m.e.w * smoothstep(0.62, 0.74, n2);
    albedo = albedo * (1.0 - 0.3 * tracks) * (1.0 - 0.45 * mud);
    // Wet ground after rain: darker, and specular.
    let wet_ground = select(0.0, wetness, ground);
    albedo = albedo * (1.0 - 0.4 * wet_ground);
    let wet = max(mud, wet_ground);

    // Light: sky, and the sun where the shadow map lets it through; cloud shadows drift over
    // the land under a broken sky.
    let visible = sun_visibility(w, n);
    let cloud = mix(1.0, 0.55 + 0.55 * value_noise(w.xy * 0.025 + 3.1), min(1.0, 4.0 * overcast * (1.0 - overcast) + 0.3 * (1.0 - overcast)));
    let sun = frame.sun_rgb.rgb * (visible * cloud);
    let lambert = max(dot(sn, sun_dir), 0.0);
    let sky = frame.ambient.rgb * (0.75 + 0.25 * sn.z);
    var color = albedo * (sky + lambert * sun);
    // Reflections: of wet ground (its own normal) and of water (ripples: the second and third
    // noises), Fresnel-weighted.
    let puddle = material == MAT_PUDDLE;
    let rn = select(sn, normalize(vec3<f32>(n2 - 0.5, n3 - 0.5, 8.0)), puddle);
    let cos_v = clamp(-dot(view, rn), 0.0, 1.0);
    let fresnel = 0.02 + 0.98 * pow5(1.0 - cos_v);
    let reflected = sky_color(reflect(view, rn));
    // A highlight of the sun: cos^64 of the half vector.
    let s16 = pow16(max(dot(sn, normalize(sun_dir - view)), 0.0));
    let s32 = s16 * s16;
    let spec = 2.0 * s32 * s32;
    color = color + wet * (spec * sun + 0.6 * fresnel * reflected);
    if puddle {
        // Water over a dark bottom; muddy puddles (the first noise) are the soil's brown and
        // reflect less.
        let muddy = 0.7 * smoothstep(0.45, 0.75, n1);
        let water = mix(vec3<f32>(0.10, 0.11, 0.09), vec3<f32>(0.29, 0.23, 0.16) * (frame.ambient.rgb + 0.5 * sun), muddy);
        color = mix(water, reflected, clamp(fresnel + 0.25, 0.0, 1.0) * mix(1.0, 0.5, muddy));
    }
    // Aerial perspective: distant things fade towards the horizon colour.
    let fog = 1.0 - exp(-depth / 350.0);
    color = mix(color, frame.horizon.rgb, fog);
    return camera_response(color, px);
}

// ---- the shading pass: a full-screen triangle ----
@vertex
fn vs_screen(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    let xy = vec2<f32>(f32((i << 1u) & 2u), f32(i & 2u)) * 2.0 - 1.0;
    return vec4<f32>(xy, 1.0, 1.0);
}

// The optical ray through pixel centre `px`, in the world frame, with optical z 1.
fn pixel_ray(px: vec2<f32>) -> vec3<f32> {
    let ray_cam = vec3<f32>((px.x - frame.intrinsics.z) / frame.intrinsics.x, (px.y - frame.intrinsics.w) / frame.intrinsics.y, 1.0);
    return (frame.world_from_camera_rot * vec4<f32>(ray_cam, 0.0)).xyz;
}

// Two full-screen draws, each limited by the geometry pass's z-buffer to its own pixels: the
// sky where nothing was drawn, the surfaces elsewhere. (One shader with a branch between the
// two costs both on llvmpipe, which runs both sides of a branch its lanes disagree on.)
@fragment
fn fs_shade_sky(@builtin(position) pixel: vec4<f32>) -> @location(0) vec4<f32> {
    let px = pixel.xy;
    return vec4<f32>(camera_response(sky_color(normalize(pixel_ray(px))), px), 1.0);
}

@fragment
fn fs_shade_surface(@builtin(position) pixel: vec4<f32>) -> @location(0) vec4<f32> {
    let px = pixel.xy;
    let at = vec2<i32>(floor(px));
    let ray = pixel_ray(px);
    let view = normalize(ray);
    let depth = bitcast<f32>(textureLoad(gbuffer_depth, at, 0).r);
    let surface = textureLoad(gbuffer_surface, at, 0).r;
    // The point on the optical ray at that depth (`ray` has optical z 1).
    let w = frame.camera_pos.xyz + ray * depth;
    let material = (surface >> 24u) & 31u;
    let ground = (surface >> 31u) == 1u;
    return vec4<f32>(shade(w, surface_normal(surface), view, material, ground, depth, px), 1.0);
}
