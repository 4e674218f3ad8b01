//! The GPU side of the camera: the device, the frame's bindings (uniform, ground class
//! texture, the sun's shadow map), the three pipelines (shadow, geometry and shading), and the
//! render targets with their readback.

use wgpu::util::DeviceExt;

use crate::sensor::camera::mesh::{Vertex, shader_constants};
use crate::sensor::camera::palette;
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
    /// Clip space of the sun's shadow map (orthographic along the sun's rays).
    pub light_view_proj: [[f32; 4]; 4],
    /// Direct sun (rgb, before exposure), w: 1 with shadows.
    pub sun_rgb: [f32; 4],
    /// Sky light on an upward surface (rgb), w: wetness.
    pub ambient: [f32; 4],
    /// Horizon colour (rgb), w: cloud cover.
    pub horizon: [f32; 4],
    /// Zenith colour (rgb), w: vignetting.
    pub zenith: [f32; 4],
    /// Exposure and white balance gain per channel (rgb), w unused.
    pub exposure: [f32; 4],
}

/// Side of the square shadow map, texels.
pub(crate) const SHADOW_MAP_PX: u32 = 1024;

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

/// The frame's bindings: the uniform buffer, the scene's bind group and layout (uniform, ground
/// classes, shadow map and its comparison sampler), the shadow pass's bind group and layout
/// (the uniform alone: the shadow map is its attachment), and the shadow map's view.
pub(crate) struct FrameBindings {
    pub uniform: wgpu::Buffer,
    pub scene: wgpu::BindGroup,
    pub scene_layout: wgpu::BindGroupLayout,
    pub shadow: wgpu::BindGroup,
    pub shadow_layout: wgpu::BindGroupLayout,
    pub shadow_map: wgpu::TextureView,
}

/// The frame uniform, the ground class texture, the shadow map and their bind groups.
pub(crate) fn frame_bindings(device: &wgpu::Device, queue: &wgpu::Queue, world: &World) -> FrameBindings {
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
            wgpu::BindGroupLayoutEntry {
                binding: 2,
                visibility: wgpu::ShaderStages::FRAGMENT,
                ty: wgpu::BindingType::Texture {
                    sample_type: wgpu::TextureSampleType::Depth,
                    view_dimension: wgpu::TextureViewDimension::D2,
                    multisampled: false,
                },
                count: None,
            },
            wgpu::BindGroupLayoutEntry {
                binding: 3,
                visibility: wgpu::ShaderStages::FRAGMENT,
                ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Comparison),
                count: None,
            },
            wgpu::BindGroupLayoutEntry {
                binding: 4,
                visibility: wgpu::ShaderStages::FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            },
        ],
    });
    let materials = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("materials"),
        contents: bytemuck::cast_slice(&palette::table()),
        usage: wgpu::BufferUsages::UNIFORM,
    });
    let shadow_map = device
        .create_texture(&wgpu::TextureDescriptor {
            label: Some("shadow map"),
            size: wgpu::Extent3d {
                width: SHADOW_MAP_PX,
                height: SHADOW_MAP_PX,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        })
        .create_view(&Default::default());
    // Bilinear comparison: each lookup is 2 x 2 percentage-closer filtering.
    let compare = device.create_sampler(&wgpu::SamplerDescriptor {
        label: Some("shadow map"),
        address_mode_u: wgpu::AddressMode::ClampToEdge,
        address_mode_v: wgpu::AddressMode::ClampToEdge,
        mag_filter: wgpu::FilterMode::Linear,
        min_filter: wgpu::FilterMode::Linear,
        compare: Some(wgpu::CompareFunction::LessEqual),
        ..Default::default()
    });
    let scene = device.create_bind_group(&wgpu::BindGroupDescriptor {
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
            wgpu::BindGroupEntry {
                binding: 2,
                resource: wgpu::BindingResource::TextureView(&shadow_map),
            },
            wgpu::BindGroupEntry {
                binding: 3,
                resource: wgpu::BindingResource::Sampler(&compare),
            },
            wgpu::BindGroupEntry {
                binding: 4,
                resource: materials.as_entire_binding(),
            },
        ],
    });
    let shadow_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("shadow layout"),
        entries: &[wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::VERTEX,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        }],
    });
    let shadow = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("shadow"),
        layout: &shadow_layout,
        entries: &[wgpu::BindGroupEntry {
            binding: 0,
            resource: uniform.as_entire_binding(),
        }],
    });
    FrameBindings {
        uniform,
        scene,
        scene_layout: layout,
        shadow,
        shadow_layout,
        shadow_map,
    }
}

/// The camera's pipelines and the layout of the G-buffer the shading pass reads.
pub(crate) struct Pipelines {
    /// Class, depth and surface of the nearest fragment (depth test).
    pub geometry: wgpu::RenderPipeline,
    /// RGB of the pixels the geometry pass drew, from the G-buffer (the z-buffer's test keeps
    /// it to them), and of the sky where it drew nothing.
    pub shade_surface: wgpu::RenderPipeline,
    pub shade_sky: wgpu::RenderPipeline,
    /// Depth only, from the sun.
    pub shadow: wgpu::RenderPipeline,
    /// Group 1 of the shading pass: the depth and surface targets.
    pub gbuffer_layout: wgpu::BindGroupLayout,
}

/// The G-buffer's formats: class, depth bits and surface (see `camera.wgsl`).
pub(crate) const GEOMETRY_FORMATS: [wgpu::TextureFormat; 3] = [
    wgpu::TextureFormat::R8Uint,
    wgpu::TextureFormat::R32Uint,
    wgpu::TextureFormat::R32Uint,
];

pub(crate) fn pipelines(device: &wgpu::Device, bindings: &FrameBindings) -> Pipelines {
    let layout = &bindings.scene_layout;
    let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("camera.wgsl"),
        source: wgpu::ShaderSource::Wgsl(format!("{}{}", shader_constants(), include_str!("camera.wgsl")).into()),
    });
    let uint_texture = |binding: u32| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Uint,
            view_dimension: wgpu::TextureViewDimension::D2,
            multisampled: false,
        },
        count: None,
    };
    let gbuffer_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("g-buffer layout"),
        entries: &[uint_texture(0), uint_texture(1)],
    });
    let geometry_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("geometry"),
        bind_group_layouts: &[Some(layout)],
        immediate_size: 0,
    });
    let shade_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("shade"),
        bind_group_layouts: &[Some(layout), Some(&gbuffer_layout)],
        immediate_size: 0,
    });
    let attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Uint32];
    let vertex_layout = || wgpu::VertexBufferLayout {
        array_stride: std::mem::size_of::<Vertex>() as u64,
        step_mode: wgpu::VertexStepMode::Vertex,
        attributes: &attributes,
    };
    let no_blend = |format| {
        Some(wgpu::ColorTargetState {
            format,
            blend: None,
            write_mask: wgpu::ColorWrites::ALL,
        })
    };
    let primitive = wgpu::PrimitiveState {
        cull_mode: None,
        ..Default::default()
    };
    // Nearest fragment wins, written to a 32-bit float z-buffer.
    let depth_test = |bias| wgpu::DepthStencilState {
        format: wgpu::TextureFormat::Depth32Float,
        depth_write_enabled: Some(true),
        depth_compare: Some(wgpu::CompareFunction::Less),
        stencil: Default::default(),
        bias,
    };
    let geometry = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("geometry"),
        layout: Some(&geometry_layout),
        vertex: wgpu::VertexState {
            module: &shader,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: &[Some(vertex_layout())],
        },
        primitive,
        depth_stencil: Some(depth_test(Default::default())),
        multisample: Default::default(),
        fragment: Some(wgpu::FragmentState {
            module: &shader,
            entry_point: Some("fs_geometry"),
            compilation_options: Default::default(),
            targets: &GEOMETRY_FORMATS.map(no_blend),
        }),
        multiview_mask: None,
        cache: None,
    });
    // The full-screen triangle lies at depth 1, the z-buffer's clear value: `Greater` passes
    // where the geometry pass drew (nearer than 1), `LessEqual` where it did not (the sky).
    let shade = |entry_point: &str, compare| {
        device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some(entry_point),
            layout: Some(&shade_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_screen"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive,
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(false),
                depth_compare: Some(compare),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some(entry_point),
                compilation_options: Default::default(),
                targets: &[no_blend(wgpu::TextureFormat::Rgba8Unorm)],
            }),
            multiview_mask: None,
            cache: None,
        })
    };
    let shade_surface = shade("fs_shade_surface", wgpu::CompareFunction::Greater);
    let shade_sky = shade("fs_shade_sky", wgpu::CompareFunction::LessEqual);
    let shadow_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("shadow"),
        bind_group_layouts: &[Some(&bindings.shadow_layout)],
        immediate_size: 0,
    });
    let shadow = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("vs_shadow"),
        layout: Some(&shadow_layout),
        vertex: wgpu::VertexState {
            module: &shader,
            entry_point: Some("vs_shadow"),
            compilation_options: Default::default(),
            buffers: &[Some(vertex_layout())],
        },
        primitive,
        // Against shadow acne on the objects' own lit faces.
        depth_stencil: Some(depth_test(wgpu::DepthBiasState {
            constant: 4,
            slope_scale: 2.0,
            clamp: 0.0,
        })),
        multisample: Default::default(),
        fragment: None,
        multiview_mask: None,
        cache: None,
    });
    Pipelines {
        geometry,
        shade_surface,
        shade_sky,
        shadow,
        gbuffer_layout,
    }
}

/// The shading pass's group 1: the geometry pass's depth and surface targets.
pub(crate) fn gbuffer_bindings(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    depth: &Target,
    surface: &Target,
) -> wgpu::BindGroup {
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("g-buffer"),
        layout,
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::TextureView(&depth.view),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: wgpu::BindingResource::TextureView(&surface.view),
            },
        ],
    })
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
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::COPY_SRC
                | wgpu::TextureUsages::TEXTURE_BINDING,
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
