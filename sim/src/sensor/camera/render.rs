//! The camera renderer: wgpu, offscreen, no window. A depth-only pass from the sun fills the
//! shadow map; the geometry pass writes the exact label image, metric depth and each pixel's
//! surface (normal, material); a full-screen pass shades every pixel once from those (deferred
//! shading: two draws, the surfaces and the sky, each kept to its pixels by the z-buffer); the sensor's blur and noise are applied to the RGB on the CPU (`light::develop`). On a machine without a GPU it runs on Mesa's software drivers (Vulkan
//! llvmpipe from Debian's `mesa-vulkan-drivers`, or GL through EGL).

use parry3d::math::{Pose, Vector};
use wgpu::util::DeviceExt;

use crate::pose::rows_4x4;
use crate::sensor::camera::gpu::{
    FrameUniform, GEOMETRY_FORMATS, SHADOW_MAP_PX, Target, depth_buffer, frame_bindings, gbuffer_bindings, open_device,
    pipelines,
};
use crate::sensor::camera::light::{Exposure, Look, SkyLight, develop_with};
use crate::sensor::camera::mesh::{
    Tile, Vertex, box_visible, frustum_planes, object_triangles, static_tiles, terrain_vertices, tolerance_at,
};
use crate::sensor::camera::model::CameraModel;
use crate::world::generate::World;

/// Near and far clip planes, metres.
const NEAR_M: f32 = 0.1;
const FAR_M: f32 = 1000.0;
/// Geometry farther than this is not drawn (fog has hidden it), metres.
const DRAW_DISTANCE_M: f32 = 400.0;
/// The shadow map covers a square of this half side across the sun's rays, centred
/// `SHADOW_AHEAD_M` ahead of the camera; beyond it nothing is shadowed. Metres.
const SHADOW_HALF_M: f32 = 60.0;
const SHADOW_AHEAD_M: f32 = 50.0;
/// Depth range of the shadow map along the sun's rays, either side of its centre, metres.
const SHADOW_DEPTH_M: f32 = 200.0;

/// Why the camera could not render.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    #[error(
        "no graphics adapter found (wgpu tried Vulkan and GL). On a machine without a GPU install Mesa's \
         software drivers: `apt-get install mesa-vulkan-drivers` (Vulkan llvmpipe) or `libegl1 libegl-mesa0 libgl1-mesa-dri` (GL)"
    )]
    NoAdapter,
    #[error("cannot open the graphics device {adapter}: {message}")]
    Device { adapter: String, message: String },
    #[error("the world's ground grid is {nx} x {ny} samples; the adapter's textures are limited to {limit}")]
    WorldTooLarge { nx: usize, ny: usize, limit: u32 },
    #[error("reading the rendered images back failed: {0}")]
    Readback(String),
}

/// One rendered frame.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFrame {
    pub width: u32,
    pub height: u32,
    /// RGB8, row-major, top row first.
    pub rgb: Vec<u8>,
    /// Exact class index per pixel (void for the sky).
    pub label: Vec<u8>,
    /// Depth along the optical axis per pixel, metres (0 for the sky).
    pub depth_m: Vec<f32>,
}

impl CameraFrame {
    /// The exact label image with the sky told apart: [`SKY_LABEL`](crate::SKY_LABEL) where
    /// it is `void` and the depth image has no surface; the label image as it is when no
    /// depth was recorded (a dataset's frames: their sky is already merged into `void`).
    pub fn label_with_sky(&self) -> Vec<u8> {
        if self.depth_m.len() != self.label.len() {
            return self.label.clone();
        }
        let void = crate::Class::Void.index();
        self.label
            .iter()
            .zip(&self.depth_m)
            .map(|(&l, &d)| if l == void && d <= 0.0 { crate::SKY_LABEL } else { l })
            .collect()
    }
}

/// A renderer bound to one world and one camera model.
pub struct CameraRenderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter_name: String,
    model: CameraModel,
    look: Look,
    sky: SkyLight,
    geometry_pipeline: wgpu::RenderPipeline,
    shade_surface_pipeline: wgpu::RenderPipeline,
    shade_sky_pipeline: wgpu::RenderPipeline,
    shadow_pipeline: wgpu::RenderPipeline,
    bind_group: wgpu::BindGroup,
    gbuffer: wgpu::BindGroup,
    shadow_bind_group: wgpu::BindGroup,
    shadow_map: wgpu::TextureView,
    uniform: wgpu::Buffer,
    static_buffer: Option<wgpu::Buffer>,
    tiles: Vec<Tile>,
    dynamic_buffer: wgpu::Buffer,
    dynamic_capacity: usize,
    index_buffer: wgpu::Buffer,
    index_capacity: usize,
    color: Target,
    label: Target,
    depth_out: Target,
    /// The G-buffer's surface target (normal and material), read by the shading pass only.
    surface: Target,
    depth: wgpu::TextureView,
    scratch: Vec<Vertex>,
    scratch_indices: Vec<u32>,
    develop_scratch: Vec<f32>,
    stats: RenderStats,
}

/// What the last frame drew, for reports.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RenderStats {
    /// Triangles of terrain and actors built for this frame.
    pub dynamic_triangles: usize,
    /// Triangles of static objects in the tiles drawn.
    pub static_triangles: usize,
    /// Triangles drawn into the sun's shadow map.
    pub shadow_triangles: usize,
    /// Time spent building the frame's meshes on the CPU, milliseconds.
    pub mesh_ms: f64,
}

fn matmul(a: &[[f32; 4]; 4], b: &[[f32; 4]; 4]) -> [[f32; 4]; 4] {
    let mut m = [[0.0f32; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            m[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

fn transpose(a: &[[f32; 4]; 4]) -> [[f32; 4]; 4] {
    let mut m = [[0.0f32; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            m[j][i] = a[i][j];
        }
    }
    m
}

impl CameraRenderer {
    /// Opens a graphics device and uploads the world's static geometry; `look` is the light,
    /// the weather and the lens and sensor.
    pub fn new(world: &World, model: &CameraModel, look: &Look) -> Result<CameraRenderer, CameraError> {
        let (device, queue, adapter_name) = open_device(world)?;
        let bindings = frame_bindings(&device, &queue, world);
        let pipelines = pipelines(&device, &bindings);

        let (static_vertices, tiles) = static_tiles(world, model.fx_px);
        let static_buffer = (!static_vertices.is_empty()).then(|| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("static objects"),
                contents: bytemuck::cast_slice(&static_vertices),
                usage: wgpu::BufferUsages::VERTEX,
            })
        });
        let dynamic_capacity = 1 << 20;
        let dynamic_buffer = Self::vertex_buffer(&device, dynamic_capacity);
        let index_capacity = 1 << 21;
        let index_buffer = Self::index_buffer(&device, index_capacity);
        let (w, h) = (model.width_px, model.height_px);
        let color = Target::new(&device, w, h, wgpu::TextureFormat::Rgba8Unorm, 4, "rgb");
        let [label_format, depth_format, surface_format] = GEOMETRY_FORMATS;
        let label = Target::new(&device, w, h, label_format, 1, "label");
        let depth_out = Target::new(&device, w, h, depth_format, 4, "depth");
        let surface = Target::new(&device, w, h, surface_format, 4, "surface");
        let gbuffer = gbuffer_bindings(&device, &pipelines.gbuffer_layout, &depth_out, &surface);
        let depth = depth_buffer(&device, w, h);
        Ok(CameraRenderer {
            device,
            queue,
            adapter_name,
            model: model.clone(),
            look: look.clone(),
            sky: look.sky_light(),
            geometry_pipeline: pipelines.geometry,
            shade_surface_pipeline: pipelines.shade_surface,
            shade_sky_pipeline: pipelines.shade_sky,
            shadow_pipeline: pipelines.shadow,
            bind_group: bindings.scene,
            gbuffer,
            shadow_bind_group: bindings.shadow,
            shadow_map: bindings.shadow_map,
            uniform: bindings.uniform,
            static_buffer,
            tiles,
            dynamic_buffer,
            dynamic_capacity,
            index_buffer,
            index_capacity,
            color,
            label,
            depth_out,
            surface,
            depth,
            scratch: Vec::new(),
            scratch_indices: Vec::new(),
            develop_scratch: Vec::new(),
            stats: RenderStats::default(),
        })
    }

    fn vertex_buffer(device: &wgpu::Device, vertices: usize) -> wgpu::Buffer {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("terrain and actors"),
            size: (vertices * std::mem::size_of::<Vertex>()) as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    fn index_buffer(device: &wgpu::Device, indices: usize) -> wgpu::Buffer {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("terrain and actor indices"),
            size: (indices * 4) as u64,
            usage: wgpu::BufferUsages::INDEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// The adapter in use, e.g. `llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan)`.
    pub fn adapter_name(&self) -> &str {
        &self.adapter_name
    }

    /// What the last frame drew.
    pub fn stats(&self) -> RenderStats {
        self.stats
    }

    /// Whether this renderer's frames have sun shadows (asked for, and a sun to cast them).
    fn shadows(&self) -> bool {
        self.look.shadows && self.sky.sun_rgb.iter().any(|&v| v > 0.0) && self.sky.sun_dir.z > 0.0
    }

    /// Renders the view of a LiDAR at `world_from_lidar` at time `t_s` (actors move), exposed
    /// with `exposure`; the sensor's noise is drawn from `noise_seed`.
    pub fn render(
        &mut self,
        world: &World,
        world_from_lidar: &Pose,
        t_s: f64,
        exposure: &Exposure,
        noise_seed: u64,
    ) -> Result<CameraFrame, CameraError> {
        let world_from_camera = *world_from_lidar * self.model.lidar_from_optical;
        let (view_proj, light_view_proj) = self.write_uniform(world, &world_from_camera, exposure);
        let planes = frustum_planes(&view_proj);
        let cam = world_from_camera.translation;
        let (dynamic_count, actors_from) = self.upload_meshes(world, cam, &planes, t_s);
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("camera") });
        if self.shadows() {
            self.draw_shadows(&mut encoder, &light_view_proj, &planes, actors_from..dynamic_count);
        }
        self.draw(&mut encoder, cam, &planes, dynamic_count);
        self.shade(&mut encoder);
        let mut frame = self.read_back(encoder)?;
        develop_with(
            &mut frame.rgb,
            frame.width as usize,
            frame.height as usize,
            &self.look.sensor,
            noise_seed,
            &mut self.develop_scratch,
        );
        Ok(frame)
    }

    /// The sun's orthographic view (rows: world to clip), centred `SHADOW_AHEAD_M` ahead of
    /// the camera on the ground plane through it, snapped to whole texels so that static
    /// shadows do not shimmer as the camera moves.
    fn light_rows(&self, world_from_camera: &Pose) -> [[f32; 4]; 4] {
        let s = self.sky.sun_dir;
        let f = -s;
        let r = if f.x.abs() < 1e-4 && f.y.abs() < 1e-4 {
            Vector::X
        } else {
            f.cross(Vector::Z).normalize()
        };
        let u = r.cross(f);
        let optical_z = world_from_camera.rotation * Vector::Z;
        let ahead = Vector::new(optical_z.x, optical_z.y, 0.0).normalize_or_zero();
        let c = world_from_camera.translation + ahead * SHADOW_AHEAD_M;
        let texel = 2.0 * SHADOW_HALF_M / SHADOW_MAP_PX as f32;
        let snap = |v: f32| (v / texel).round() * texel;
        let (cr, cu, cf) = (snap(r.dot(c)), snap(u.dot(c)), f.dot(c));
        let (k, d) = (1.0 / SHADOW_HALF_M, 0.5 / SHADOW_DEPTH_M);
        [
            [r.x * k, r.y * k, r.z * k, -cr * k],
            [u.x * k, u.y * k, u.z * k, -cu * k],
            [f.x * d, f.y * d, f.z * d, 0.5 - cf * d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// Writes the frame uniform; returns the view-projection matrix (column-major, as the
    /// shader reads it) and the shadow map's (rows).
    fn write_uniform(
        &self,
        world: &World,
        world_from_camera: &Pose,
        exposure: &Exposure,
    ) -> ([[f32; 4]; 4], [[f32; 4]; 4]) {
        let m = &self.model;
        let (w, h) = (m.width_px, m.height_px);
        let camera_from_world = rows_4x4(&world_from_camera.inverse());
        let (a, b) = (FAR_M / (FAR_M - NEAR_M), -FAR_M * NEAR_M / (FAR_M - NEAR_M));
        let proj = [
            [2.0 * m.fx_px / w as f32, 0.0, 2.0 * m.cx_px / w as f32 - 1.0, 0.0],
            [0.0, -2.0 * m.fy_px / h as f32, 1.0 - 2.0 * m.cy_px / h as f32, 0.0],
            [0.0, 0.0, a, b],
            [0.0, 0.0, 1.0, 0.0],
        ];
        let view_proj = transpose(&matmul(&proj, &camera_from_world));
        let mut rot = rows_4x4(world_from_camera);
        rot[0][3] = 0.0;
        rot[1][3] = 0.0;
        rot[2][3] = 0.0;
        let g = &world.grid;
        let cam = world_from_camera.translation;
        let light = self.light_rows(world_from_camera);
        let sky = &self.sky;
        let gain = exposure.gain_rgb.map(|v| v * sky.auto_gain);
        let uniform = FrameUniform {
            view_proj,
            camera_from_world: transpose(&camera_from_world),
            world_from_camera_rot: transpose(&rot),
            camera_pos: [cam.x, cam.y, cam.z, 1.0],
            sun_dir: [sky.sun_dir.x, sky.sun_dir.y, sky.sun_dir.z, 0.0],
            intrinsics: [m.fx_px, m.fy_px, m.cx_px, m.cy_px],
            grid: [g.origin_m[0], g.origin_m[1], g.cell_size_m, g.nx as f32],
            grid2: [g.ny as f32, w as f32, h as f32, 0.0],
            light_view_proj: transpose(&light),
            sun_rgb: [
                sky.sun_rgb[0],
                sky.sun_rgb[1],
                sky.sun_rgb[2],
                if self.shadows() { 1.0 } else { 0.0 },
            ],
            ambient: [
                sky.ambient_rgb[0],
                sky.ambient_rgb[1],
                sky.ambient_rgb[2],
                self.look.wetness,
            ],
            horizon: [
                sky.horizon_rgb[0],
                sky.horizon_rgb[1],
                sky.horizon_rgb[2],
                self.look.overcast,
            ],
            zenith: [
                sky.zenith_rgb[0],
                sky.zenith_rgb[1],
                sky.zenith_rgb[2],
                self.look.vignetting,
            ],
            exposure: [gain[0], gain[1], gain[2], 0.0],
        };
        self.queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&uniform));
        (view_proj, light)
    }

    /// Builds and uploads the terrain around the camera and the actors at time `t_s`; returns
    /// the index count to draw and the first index of the actors.
    fn upload_meshes(&mut self, world: &World, cam: Vector, planes: &[[f32; 4]; 5], t_s: f64) -> (u32, u32) {
        let mesh_start = std::time::Instant::now();
        let mut scratch = std::mem::take(&mut self.scratch);
        let mut indices = std::mem::take(&mut self.scratch_indices);
        scratch.clear();
        indices.clear();
        terrain_vertices(
            world,
            cam,
            planes,
            self.model.fx_px,
            DRAW_DISTANCE_M,
            &mut scratch,
            &mut indices,
        );
        let actors_from = indices.len() as u32;
        for (k, actor) in world.actors.iter().enumerate() {
            let first = scratch.len() as u32;
            let pose = world.actor_pose(k, t_s);
            let distance = (pose.translation - cam).length();
            object_triangles(
                &actor.object,
                &pose,
                tolerance_at(distance, self.model.fx_px),
                &mut scratch,
            );
            indices.extend(first..scratch.len() as u32);
        }
        if scratch.len() > self.dynamic_capacity {
            self.dynamic_capacity = scratch.len().next_power_of_two();
            self.dynamic_buffer = Self::vertex_buffer(&self.device, self.dynamic_capacity);
        }
        if indices.len() > self.index_capacity {
            self.index_capacity = indices.len().next_power_of_two();
            self.index_buffer = Self::index_buffer(&self.device, self.index_capacity);
        }
        self.queue
            .write_buffer(&self.dynamic_buffer, 0, bytemuck::cast_slice(&scratch));
        self.queue
            .write_buffer(&self.index_buffer, 0, bytemuck::cast_slice(&indices));
        let dynamic_count = indices.len() as u32;
        self.stats = RenderStats {
            dynamic_triangles: indices.len() / 3,
            static_triangles: 0,
            shadow_triangles: 0,
            mesh_ms: mesh_start.elapsed().as_secs_f64() * 1e3,
        };
        self.scratch = scratch;
        self.scratch_indices = indices;
        (dynamic_count, actors_from)
    }

    /// The shadow pass: the static object tiles inside the shadow map's square whose shadows
    /// can fall into the camera's view (`planes`), and the actors (`actors`, a range of the
    /// dynamic indices), depth only, from the sun. The terrain casts no shadow (hills shadow
    /// each other only with the sun a few degrees high).
    fn draw_shadows(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        light: &[[f32; 4]; 4],
        planes: &[[f32; 4]; 5],
        actors: std::ops::Range<u32>,
    ) {
        let s = self.sky.sun_dir;
        // Where a point's shadow falls, per metre of its height above the ground.
        let run = [-s.x / s.z.max(0.05), -s.y / s.z.max(0.05)];
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("shadow map"),
            color_attachments: &[],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &self.shadow_map,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Store,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, &self.shadow_bind_group, &[]);
        pass.set_pipeline(&self.shadow_pipeline);
        if let Some(buffer) = &self.static_buffer {
            pass.set_vertex_buffer(0, buffer.slice(..));
            for tile in &self.tiles {
                // The tile's box in the sun's view: drawn when it overlaps the map's square.
                let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
                for corner in 0..8 {
                    let p = [
                        if corner & 1 == 0 { tile.min[0] } else { tile.max[0] },
                        if corner & 2 == 0 { tile.min[1] } else { tile.max[1] },
                        if corner & 4 == 0 { tile.min[2] } else { tile.max[2] },
                    ];
                    for a in 0..2 {
                        let v = light[a][0] * p[0] + light[a][1] * p[1] + light[a][2] * p[2] + light[a][3];
                        lo[a] = lo[a].min(v);
                        hi[a] = hi[a].max(v);
                    }
                }
                if lo.iter().any(|&v| v > 1.0) || hi.iter().any(|&v| v < -1.0) {
                    continue;
                }
                // The tile and its shadow on ground down to 10 m below it: drawn only when that
                // box meets the camera's frustum.
                let reach = tile.max[2] - tile.min[2] + 10.0;
                let (mut min, mut max) = (tile.min, tile.max);
                for a in 0..2 {
                    min[a] = min[a].min(tile.min[a] + run[a] * reach);
                    max[a] = max[a].max(tile.max[a] + run[a] * reach);
                }
                min[2] -= 10.0;
                if !box_visible(planes, min, max) {
                    continue;
                }
                // The coarse tessellation: a shadow's outline needs less than the object's
                // surface (the normal offset of the lookup and the depth bias cover the
                // difference), and llvmpipe's cost of the pass is in its triangles.
                let (first, count) = tile.coarsest();
                pass.draw(first..first + count, 0..1);
                self.stats.shadow_triangles += count as usize / 3;
            }
        }
        if !actors.is_empty() {
            pass.set_vertex_buffer(0, self.dynamic_buffer.slice(..));
            pass.set_index_buffer(self.index_buffer.slice(..), wgpu::IndexFormat::Uint32);
            self.stats.shadow_triangles += actors.len() / 3;
            pass.draw_indexed(actors, 0, 0..1);
        }
    }

    /// The geometry pass: front to back, so that the depth test rejects hidden fragments early:
    /// near object tiles, then terrain and actors (built near to far). Where nothing is drawn
    /// the targets keep their clear value: void, depth 0 (the sky).
    fn draw(&mut self, encoder: &mut wgpu::CommandEncoder, cam: Vector, planes: &[[f32; 4]; 5], dynamic_count: u32) {
        fn attach(t: &Target) -> Option<wgpu::RenderPassColorAttachment<'_>> {
            Some(wgpu::RenderPassColorAttachment {
                view: &t.view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                    store: wgpu::StoreOp::Store,
                },
            })
        }
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("camera"),
            color_attachments: &[attach(&self.label), attach(&self.depth_out), attach(&self.surface)],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &self.depth,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    // Kept for the shading pass's test (sky or surface).
                    store: wgpu::StoreOp::Store,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.set_pipeline(&self.geometry_pipeline);
        if let Some(buffer) = &self.static_buffer {
            let mut visible: Vec<(f32, &Tile)> = self
                .tiles
                .iter()
                .filter_map(|tile| {
                    let dx = cam.x - cam.x.clamp(tile.min[0], tile.max[0]);
                    let dy = cam.y - cam.y.clamp(tile.min[1], tile.max[1]);
                    let d = dx.hypot(dy);
                    (d <= DRAW_DISTANCE_M && box_visible(planes, tile.min, tile.max)).then_some((d, tile))
                })
                .collect();
            visible.sort_by(|a, b| a.0.total_cmp(&b.0));
            pass.set_vertex_buffer(0, buffer.slice(..));
            for (d, tile) in visible {
                let (first, count) = tile.level_at(d);
                pass.draw(first..first + count, 0..1);
                self.stats.static_triangles += count as usize / 3;
            }
        }
        if dynamic_count > 0 {
            pass.set_vertex_buffer(0, self.dynamic_buffer.slice(..));
            pass.set_index_buffer(self.index_buffer.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..dynamic_count, 0, 0..1);
        }
    }

    /// The shading pass: every pixel shaded once, from the G-buffer where the geometry pass
    /// drew and as the sky where it did not: two full-screen triangles, each kept to its
    /// pixels by the geometry pass's z-buffer (read only).
    fn shade(&self, encoder: &mut wgpu::CommandEncoder) {
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("shade"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &self.color.view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &self.depth,
                depth_ops: None,
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.set_bind_group(1, &self.gbuffer, &[]);
        pass.set_pipeline(&self.shade_surface_pipeline);
        pass.draw(0..3, 0..1);
        pass.set_pipeline(&self.shade_sky_pipeline);
        pass.draw(0..3, 0..1);
    }

    /// Copies the targets into their readback buffers, submits, waits and reads them.
    fn read_back(&self, mut encoder: wgpu::CommandEncoder) -> Result<CameraFrame, CameraError> {
        let (w, h) = (self.model.width_px, self.model.height_px);
        for t in [&self.color, &self.label, &self.depth_out] {
            encoder.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: &t.texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: &t.readback,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(t.padded_row),
                        rows_per_image: Some(h),
                    },
                },
                wgpu::Extent3d {
                    width: w,
                    height: h,
                    depth_or_array_layers: 1,
                },
            );
        }
        self.queue.submit([encoder.finish()]);
        for t in [&self.color, &self.label, &self.depth_out] {
            t.readback.map_async(wgpu::MapMode::Read, .., |_| {});
        }
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| CameraError::Readback(e.to_string()))?;
        let rgba = self.color.read(w, h)?;
        let label = self.label.read(w, h)?;
        let depth_bytes = self.depth_out.read(w, h)?;
        let rgb = rgba.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
        let depth_m = depth_bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        Ok(CameraFrame {
            width: w,
            height: h,
            rgb,
            label,
            depth_m,
        })
    }
}
