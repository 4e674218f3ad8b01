// The camera pass: one draw writes RGB, the exact class id and the metric depth.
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
    // samples along y, unused...
    grid2: vec4<f32>,
};

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var ground_class: texture_2d<u32>;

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

struct FsOut {
    @location(0) rgb: vec4<f32>,
    @location(1) class_id: u32,
    // Metric depth as the bits of an f32 (R32Uint is renderable on GL ES too; R32Float is not).
    @location(2) depth: u32,
};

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

fn fbm(p: vec2<f32>) -> f32 {
    return 0.5 * value_noise(p) + 0.3 * value_noise(p * 2.03 + 17.1) + 0.2 * value_noise(p * 4.11 - 5.3);
}

fn sky_color(dir: vec3<f32>) -> vec3<f32> {
    let e = clamp(dir.z, -0.2, 1.0);
    let horizon = vec3<f32>(0.78, 0.84, 0.90);
    let zenith = vec3<f32>(0.32, 0.52, 0.82);
    let sun = pow(max(dot(dir, frame.sun_dir.xyz), 0.0), 200.0);
    return mix(horizon, zenith, pow(max(e, 0.0), 0.6)) + vec3<f32>(1.0, 0.95, 0.8) * sun;
}

// Material albedo with procedural variation. Close hues for dirt, mud and rubble on purpose.
fn albedo(material: u32, w: vec3<f32>, n: vec3<f32>) -> vec3<f32> {
    let p = w.xy;
    // Three scales of value noise (one lattice each: llvmpipe runs this per pixel on the CPU).
    let lo = value_noise(p * 0.15);
    let mid = value_noise(p * 1.3 + 7.7);
    let hi = value_noise(p * 9.0);
    switch material {
        case MAT_ROAD: { // road: gravel, dusty in places (towards dirt)
            let gravel = mix(vec3<f32>(0.42, 0.40, 0.37), vec3<f32>(0.55, 0.52, 0.47), mid);
            return mix(gravel, vec3<f32>(0.44, 0.35, 0.25), 0.5 * smoothstep(0.35, 0.8, lo)) * (0.85 + 0.3 * hi);
        }
        case MAT_GRASS: { // grass: several shades, dry patches
            let green = mix(vec3<f32>(0.16, 0.34, 0.08), vec3<f32>(0.30, 0.46, 0.14), lo);
            let dry = vec3<f32>(0.45, 0.44, 0.22);
            // Dry patches go straw and brown, close to dirt.
            return mix(green, dry, smoothstep(0.45, 0.8, mid) * 0.85) * (0.75 + 0.5 * hi);
        }
        case MAT_DIRT: { // dirt and mud
            let dirt = vec3<f32>(0.44, 0.33, 0.22);
            let mud = vec3<f32>(0.28, 0.21, 0.15);
            let moss = vec3<f32>(0.30, 0.33, 0.16);
            let soil = mix(dirt, mud, smoothstep(0.4, 0.7, lo));
            return mix(soil, moss, 0.45 * smoothstep(0.55, 0.9, mid)) * (0.8 + 0.35 * mid) * (0.9 + 0.2 * hi);
        }
        case MAT_RUBBLE: { // rubble: grey-brown broken stone
            let stone = mix(vec3<f32>(0.40, 0.36, 0.31), vec3<f32>(0.52, 0.50, 0.47), value_noise(p * 4.0));
            // Earth between the stones, like dirt.
            return mix(stone, vec3<f32>(0.42, 0.32, 0.22), 0.4 * smoothstep(0.3, 0.7, mid)) * (0.7 + 0.5 * hi);
        }
        case MAT_VOID: { // void: leaf litter and debris
            return mix(vec3<f32>(0.30, 0.24, 0.16), vec3<f32>(0.22, 0.20, 0.14), mid) * (0.8 + 0.3 * hi);
        }
        case MAT_BARK: { // bark
            return vec3<f32>(0.30, 0.22, 0.15) * (0.7 + 0.5 * value_noise(vec2<f32>(atan2(n.y, n.x) * 6.0, w.z * 12.0)));
        }
        case MAT_LEAVES: { // broadleaf crown
            let v = value_noise(vec2<f32>(w.x * 3.0 + w.z * 2.0, w.y * 3.0 - w.z * 2.0));
            return mix(vec3<f32>(0.10, 0.28, 0.07), vec3<f32>(0.22, 0.42, 0.12), v) * (0.7 + 0.4 * hi);
        }
        case MAT_NEEDLES: { // needles
            let v = value_noise(vec2<f32>(w.x * 5.0 + w.z * 3.0, w.y * 5.0));
            return mix(vec3<f32>(0.06, 0.20, 0.08), vec3<f32>(0.12, 0.30, 0.12), v);
        }
        case MAT_BUSH: { // bush leaves
            let v = value_noise(vec2<f32>(w.x * 6.0 + w.z * 4.0, w.y * 6.0 - w.z));
            return mix(vec3<f32>(0.14, 0.30, 0.08), vec3<f32>(0.26, 0.40, 0.10), v) * (0.75 + 0.4 * hi);
        }
        case MAT_ROCK: { // rock
            return mix(vec3<f32>(0.45, 0.43, 0.40), vec3<f32>(0.58, 0.56, 0.52), value_noise(w.xy * 3.0 + w.z)) * (0.8 + 0.3 * hi);
        }
        case MAT_LOG: { return vec3<f32>(0.36, 0.27, 0.18) * (0.8 + 0.3 * hi); } // log
        case MAT_POLE: { return vec3<f32>(0.40, 0.32, 0.22); } // pole
        case MAT_FENCE: { return vec3<f32>(0.55, 0.45, 0.32) * (0.85 + 0.2 * hi); } // fence
        case MAT_WALL: { return vec3<f32>(0.70, 0.66, 0.58); } // wall
        case MAT_ROOF: { return vec3<f32>(0.45, 0.18, 0.14); } // roof
        case MAT_PERSON: { return vec3<f32>(0.20, 0.25, 0.55); } // person: jacket
        case MAT_VEHICLE: { return vec3<f32>(0.65, 0.10, 0.08); } // vehicle paint
        default: { return vec3<f32>(0.5, 0.5, 0.5); }
    }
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

@fragment
fn fs_main(in: VsOut) -> FsOut {
    var class_id = in.packed & 0xffu;
    var material = (in.packed >> 8u) & 0xffu;
    if material == MAT_TERRAIN {
        // Terrain: the class of the nearest ground sample.
        let g = vec2<f32>((in.world.x - frame.grid.x) / frame.grid.z, (in.world.y - frame.grid.y) / frame.grid.z);
        let ix = clamp(i32(floor(g.x + 0.5)), 0, i32(frame.grid.w) - 1);
        let iy = clamp(i32(floor(g.y + 0.5)), 0, i32(frame.grid2.x) - 1);
        class_id = textureLoad(ground_class, vec2<i32>(ix, iy), 0).r;
        material = ground_material(class_id);
    }
    let view = normalize(in.world - frame.camera_pos.xyz);
    var n = normalize(in.normal);
    if dot(n, view) > 0.0 {
        n = -n;
    }
    var color: vec3<f32>;
    if material == MAT_PUDDLE {
        // Puddle: the sky reflected, Fresnel-weighted over dark water, with ripples.
        let ripple = vec3<f32>(value_noise(in.world.xy * 6.0) - 0.5, value_noise(in.world.xy * 6.0 + 9.0) - 0.5, 8.0);
        let wn = normalize(ripple);
        let r = reflect(view, wn);
        let cos_t = clamp(-dot(view, wn), 0.0, 1.0);
        let fresnel = 0.02 + 0.98 * pow(1.0 - cos_t, 5.0);
        let water = vec3<f32>(0.10, 0.11, 0.09);
        color = mix(water, sky_color(r), clamp(fresnel + 0.25, 0.0, 1.0));
    } else {
        let a = albedo(material, in.world, n);
        // Cloud shadows drifting over the land: the same class is bright here, dim there.
        let cloud = 0.55 + 0.55 * value_noise(in.world.xy * 0.025 + 3.1);
        let sun = max(dot(n, frame.sun_dir.xyz), 0.0) * cloud;
        let sky = 0.35 + 0.15 * n.z;
        color = a * (sky + 0.85 * sun);
    }
    // Aerial perspective: distant things fade towards the horizon colour.
    let fog = 1.0 - exp(-in.depth / 350.0);
    color = mix(color, vec3<f32>(0.78, 0.84, 0.90), fog);
    var out: FsOut;
    out.rgb = vec4<f32>(clamp(color, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
    out.class_id = class_id;
    out.depth = bitcast<u32>(in.depth);
    return out;
}

// ---- the sky: a full-screen triangle behind everything ----
struct SkyOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) ndc: vec2<f32>,
};

@vertex
fn vs_sky(@builtin(vertex_index) i: u32) -> SkyOut {
    let xy = vec2<f32>(f32((i << 1u) & 2u), f32(i & 2u)) * 2.0 - 1.0;
    var out: SkyOut;
    out.clip = vec4<f32>(xy, 1.0, 1.0);
    out.ndc = xy;
    return out;
}

@fragment
fn fs_sky(in: SkyOut) -> FsOut {
    // Pixel -> optical ray -> world direction.
    let size = frame.grid2.yz;
    let u = (in.ndc.x * 0.5 + 0.5) * size.x;
    let v = (0.5 - in.ndc.y * 0.5) * size.y;
    let ray_cam = vec3<f32>((u - frame.intrinsics.z) / frame.intrinsics.x, (v - frame.intrinsics.w) / frame.intrinsics.y, 1.0);
    let dir = normalize((frame.world_from_camera_rot * vec4<f32>(ray_cam, 0.0)).xyz);
    var out: FsOut;
    out.rgb = vec4<f32>(sky_color(dir), 1.0);
    out.class_id = CLASS_VOID; // the sky
    out.depth = 0u;
    return out;
}
