//! The GPU side of the camera: the device, the frame's bindings (uniform and ground class
//! texture), the two pipelines (scene and sky), and the render targets with their readback.

use wgpu::util::DeviceExt;

use crate::sensor::camera::mesh::{Vertex, shader_constants};
use crate::sensor::camera::render::CameraError;
use crate::world::generate::World;

/// The per-frame uniform of the shader.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct FrameUniform {
    pub view_proj: [[f32; 4]; 4],
    pub camera_from_world: [[f32; 4]; 4],
    pub world_from_camera_rot: [[f32; 4]; 4],
    pub camera_pos: [f32; 4],
    pub sun_dir: [f32; 4],
    pub intrinsics: [f32; 4],
    pub grid: [f32; 4],
    pub grid2: [f32; 4],
}

/// One colour target and the buffer it is copied into for reading.
pub(crate) struct Target {
    pub texture: wgpu::Texture,
    pub view: wgpu::TextureView,
    pub readback: wgpu::Buffer,
    pub bytes_per_pixel: u32,
    pub padded_row: u32,
}

/// Opens a graphics device able to hold the world's ground grid as a texture; returns it with
/// its queue and the adapter's name.
pub(crate) fn open_device(world: &World) -> Result<(wgpu::Device, wgpu::Queue, String), CameraError> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        ..Default::default()
    }))
    .map_err(|_| CameraError::NoAdapter)?;
    let info = adapter.get_info();
    let adapter_name = format!("{} ({:?})", info.name, info.backend);
    let limits = adapter.limits();
    let g = &world.grid;
    if g.nx as u32 > limits.max_texture_dimension_2d || g.ny as u32 > limits.max_texture_dimension_2d {
        return Err(CameraError::WorldTooLarge {
            nx: g.nx,
            ny: g.ny,
            limit: limits.max_texture_dimension_2d,
        });
    }
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("ufo-bench camera"),
        required_features: wgpu::Features::empty(),
        required_limits: limits,
        ..Default::default()
    }))
    .map_err(|e| CameraError::Device {
        adapter: adapter_name.clone(),
        message: e.to_string(),
    })?;
    Ok((device, queue, adapter_name))
}

/// The frame uniform, the ground class texture and their bind group (and its layout).
pub(crate) fn frame_bindings(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    world: &World,
) -> (wgpu::Buffer, wgpu::BindGroup, wgpu::BindGroupLayout) {
    let g = &world.grid;
    let uniform = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("frame"),
        size: std::mem::size_of::<FrameUniform>() as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let ground: Vec<u8> = world.ground.iter().map(|c| c.index()).collect();
    let class_texture = device.create_texture_with_data(
        queue,
        &wgpu::TextureDescriptor {
            label: Some("ground classes"),
            size: wgpu::Extent3d {
                width: g.nx as u32,
                height: g.ny as u32,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::R8Uint,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        },
        wgpu::util::TextureDataOrder::LayerMajor,
        &ground,
    );
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("frame layout"),
        entries: &[
            wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            },
            wgpu::BindGroupLayoutEntry {
                binding: 1,
                visibility: wgpu::ShaderStages::FRAGMENT,
                ty: wgpu::BindingType::Texture {
                    sample_type: wgpu::TextureSampleType::Uint,
                    view_dimension: wgpu::TextureViewDimension::D2,
                    multisampled: false,
                },
                count: None,
            },
        ],
    });
    let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("frame"),
        layout: &layout,
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: uniform.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: wgpu::BindingResource::TextureView(&class_texture.create_view(&Default::default())),
            },
        ],
    });
    (uniform, bind_group, layout)
}

/// The scene pipeline (RGB, class and depth targets, depth test) and the sky pipeline.
pub(crate) fn pipelines(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
) -> (wgpu::RenderPipeline, wgpu::RenderPipeline) {
    let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("camera.wgsl"),
        source: wgpu::ShaderSource::Wgsl(format!("{}{}", shader_constants(), include_str!("camera.wgsl")).into()),
    });
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("camera"),
        bind_group_layouts: &[Some(layout)],
        immediate_size: 0,
    });
    let targets = [
        Some(wgpu::ColorTargetState {
            format: wgpu::TextureFormat::Rgba8Unorm,
            blend: None,
            write_mask: wgpu::ColorWrites::ALL,
        }),
        Some(wgpu::ColorTargetState {
            format: wgpu::TextureFormat::R8Uint,
            blend: None,
            write_mask: wgpu::ColorWrites::ALL,
        }),
        Some(wgpu::ColorTargetState {
            format: wgpu::TextureFormat::R32Uint,
            blend: None,
            write_mask: wgpu::ColorWrites::ALL,
        }),
    ];
    let attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Uint32];
    let make = |vs: &str,
                fs: &str,
                buffers: &[Option<wgpu::VertexBufferLayout>],
                depth_write: bool,
                compare: wgpu::CompareFunction| {
        device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some(vs),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some(vs),
                compilation_options: Default::default(),
                buffers,
            },
            primitive: wgpu::PrimitiveState {
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(depth_write),
                depth_compare: Some(compare),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some(fs),
                compilation_options: Default::default(),
                targets: &targets,
            }),
            multiview_mask: None,
            cache: None,
        })
    };
    let vertex_layout = wgpu::VertexBufferLayout {
        array_stride: std::mem::size_of::<Vertex>() as u64,
        step_mode: wgpu::VertexStepMode::Vertex,
        attributes: &attributes,
    };
    let pipeline = make(
        "vs_main",
        "fs_main",
        &[Some(vertex_layout)],
        true,
        wgpu::CompareFunction::Less,
    );
    let sky_pipeline = make("vs_sky", "fs_sky", &[], false, wgpu::CompareFunction::LessEqual);
    (pipeline, sky_pipeline)
}

impl Target {
    /// A `w` x `h` render target of `format` (`bpp` bytes a pixel) with its readback buffer.
    pub(crate) fn new(
        device: &wgpu::Device,
        w: u32,
        h: u32,
        format: wgpu::TextureFormat,
        bpp: u32,
        label: &str,
    ) -> Target {
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some(label),
            size: wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let padded_row = (w * bpp).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (padded_row * h) as u64,
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        let view = texture.create_view(&Default::default());
        Target {
            texture,
            view,
            readback,
            bytes_per_pixel: bpp,
            padded_row,
        }
    }

    /// The mapped readback buffer as tightly packed rows; unmaps it.
    pub(crate) fn read(&self, w: u32, h: u32) -> Result<Vec<u8>, CameraError> {
        let view = self
            .readback
            .get_mapped_range(..)
            .map_err(|e| CameraError::Readback(format!("{e:?}")))?;
        let row = (w * self.bytes_per_pixel) as usize;
        let mut out = Vec::with_capacity(row * h as usize);
        for y in 0..h as usize {
            let start = y * self.padded_row as usize;
            out.extend_from_slice(&view[start..start + row]);
        }
        drop(view);
        self.readback.unmap();
        Ok(out)
    }
}

/// The z-buffer of a `w` x `h` frame.
pub(crate) fn depth_buffer(device: &wgpu::Device, w: u32, h: u32) -> wgpu::TextureView {
    device
        .create_texture(&wgpu::TextureDescriptor {
            label: Some("z-buffer"),
            size: wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        })
        .create_view(&Default::default())
}
