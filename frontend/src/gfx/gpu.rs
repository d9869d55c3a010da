//! The scene view's wgpu renderer: WebGPU where the browser offers an
//! adapter, WebGL2 otherwise (`wgpu::util::new_instance_with_webgpu_detection`
//! decides before any canvas context exists, so the fallback can still take
//! the canvas).
//!
//! Three draws per frame: the road (triangles), the functional-sensitivity
//! heatmap — a fragment shader that sums every agent's oriented Gaussian at
//! each pixel and maps it through the white → accent → ink ramp — once per
//! panel, then agents, marks and plans (triangles) over it.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::gfx::scene_geom::{CSS_H, CSS_W, MAX_BLOBS, PanelHeat, SceneFrame, Vertex};
use cadet_report::palette::{PANEL, rgb};

const SHADER: &str = r"
struct Heat {
    rect: vec4<f32>,
    world: vec4<f32>,
    params: vec4<f32>,
    blobs: array<vec4<f32>, 64>,
};
@group(0) @binding(0) var<uniform> heat: Heat;

struct GeomOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) color: vec4<f32>,
};

fn to_target(c: vec3<f32>) -> vec3<f32> {
    // params.z = 1: the surface is sRGB, so write linear values.
    if (heat.params.z > 0.5) {
        return pow(c, vec3<f32>(2.2));
    }
    return c;
}

@vertex
fn vs_geom(@location(0) pos: vec2<f32>, @location(1) color: vec4<f32>) -> GeomOut {
    var o: GeomOut;
    o.pos = vec4<f32>(pos, 0.0, 1.0);
    o.color = color;
    return o;
}

@fragment
fn fs_geom(v: GeomOut) -> @location(0) vec4<f32> {
    return vec4<f32>(to_target(v.color.rgb), v.color.a);
}

struct HeatOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) world: vec2<f32>,
};

@vertex
fn vs_heat(@builtin(vertex_index) i: u32) -> HeatOut {
    var corners = array<vec2<f32>, 6>(
        vec2<f32>(0.0, 0.0), vec2<f32>(1.0, 0.0), vec2<f32>(0.0, 1.0),
        vec2<f32>(0.0, 1.0), vec2<f32>(1.0, 0.0), vec2<f32>(1.0, 1.0));
    let c = corners[i];
    var o: HeatOut;
    o.pos = vec4<f32>(mix(heat.rect.x, heat.rect.z, c.x), mix(heat.rect.y, heat.rect.w, c.y), 0.0, 1.0);
    // world = (x forward, y left): x runs up the panel, y runs right to left.
    o.world = vec2<f32>(mix(heat.world.z, heat.world.w, c.y), mix(heat.world.x, heat.world.y, c.x));
    return o;
}

@fragment
fn fs_heat(v: HeatOut) -> @location(0) vec4<f32> {
    var f = 0.0;
    let n = u32(heat.params.x);
    for (var k = 0u; k < n; k = k + 1u) {
        let a = heat.blobs[2u * k];
        let b = heat.blobs[2u * k + 1u];
        let d = v.world - a.xy;
        let along = (d.x * a.z + d.y * a.w) / b.x;
        let across = (-d.x * a.w + d.y * a.z) / b.y;
        f = f + b.z * exp(-0.5 * (along * along + across * across));
    }
    let t = clamp(f * heat.params.y, 0.0, 1.0);
    let white = vec3<f32>(1.0, 1.0, 1.0);
    let accent = vec3<f32>(0.165, 0.365, 0.561);
    let ink = vec3<f32>(0.078, 0.090, 0.106);
    var c = mix(white, accent, clamp(t / 0.55, 0.0, 1.0));
    if (t > 0.55) {
        c = mix(accent, ink, (t - 0.55) / 0.45);
    }
    let alpha = smoothstep(0.0, 0.12, t) * 0.9;
    return vec4<f32>(to_target(c), alpha);
}
";

/// Bytes of one panel's heat uniform: 3 vec4 + 64 vec4.
const HEAT_BYTES: usize = (3 + 2 * MAX_BLOBS) * 16;

#[derive(Debug)]
pub struct Renderer {
    /// Kept alive: dropping the instance invalidates the WebGPU surface.
    _instance: wgpu::Instance,
    _adapter: wgpu::Adapter,
    canvas: web_sys::HtmlCanvasElement,
    surface: wgpu::Surface<'static>,
    device: wgpu::Device,
    queue: wgpu::Queue,
    config: wgpu::SurfaceConfiguration,
    geom: wgpu::RenderPipeline,
    heat: wgpu::RenderPipeline,
    heat_buffers: [wgpu::Buffer; 2],
    heat_groups: [wgpu::BindGroup; 2],
    /// Vertex storage, grown as needed and filled with `write_buffer` (a
    /// buffer mapped at creation may be refused past a few KB).
    vertices: wgpu::Buffer,
    srgb: bool,
    /// Set once the device is lost (headless Chromium's SwiftShader WebGPU
    /// loses it at the first canvas frame): no GPU call is made after that.
    lost: Arc<AtomicBool>,
    /// "WebGPU" or "WebGL2".
    pub backend: &'static str,
}

fn heat_bytes(p: &PanelHeat, srgb: bool) -> Vec<u8> {
    let mut f: Vec<f32> = Vec::with_capacity(HEAT_BYTES / 4);
    f.extend(p.rect);
    f.extend(p.world);
    f.extend([p.count.min(MAX_BLOBS) as f32, p.inv_vmax, if srgb { 1.0 } else { 0.0 }, 0.0]);
    for b in p.blobs.iter().take(MAX_BLOBS) {
        f.extend(b);
    }
    f.resize(HEAT_BYTES / 4, 0.0);
    f.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn vertex_bytes(v: &[Vertex]) -> Vec<u8> {
    v.iter().flat_map(|v| v.pos.iter().chain(&v.color).flat_map(|x| x.to_le_bytes())).collect()
}

fn vertex_buffer(device: &wgpu::Device, size: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("scene vertices"),
        size,
        usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// A WebGPU instance and adapter, when the browser offers an adapter. The
/// adapter is asked for before any canvas context exists, so the WebGL2
/// fallback can still take the canvas; and it is the adapter the device is
/// made from (a throwaway probe adapter, as `new_instance_with_webgpu_detection`
/// makes, loses the device in Chromium once it is collected).
async fn webgpu_adapter() -> Option<(wgpu::Instance, wgpu::Adapter)> {
    let window = web_sys::window()?;
    let gpu = js_sys::Reflect::get(&window.navigator(), &"gpu".into()).ok()?;
    if gpu.is_undefined() || gpu.is_null() {
        return None;
    }
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::BROWSER_WEBGPU;
    let instance = wgpu::Instance::new(desc);
    let adapter = instance.request_adapter(&wgpu::RequestAdapterOptions::default()).await.ok()?;
    Some((instance, adapter))
}

fn drawing_size() -> (u32, u32) {
    let dpr = web_sys::window().map_or(1.0, |w| w.device_pixel_ratio()).clamp(1.0, 2.0);
    ((CSS_W * dpr).round() as u32, (CSS_H * dpr).round() as u32)
}

impl Renderer {
    /// A renderer on `canvas`: WebGPU when `allow_webgpu` and the browser
    /// offers an adapter, else WebGL2. `on_lost` runs once if the device is
    /// lost later (the caller then starts another renderer on a fresh canvas).
    pub async fn new(canvas: web_sys::HtmlCanvasElement, allow_webgpu: bool, on_lost: impl Fn() + Send + 'static) -> Result<Self, String> {
        let (w, h) = drawing_size();
        canvas.set_width(w);
        canvas.set_height(h);
        let webgpu = if allow_webgpu { webgpu_adapter().await } else { None };
        let (instance, surface, adapter) = if let Some((instance, adapter)) = webgpu {
            let surface = instance.create_surface(wgpu::SurfaceTarget::Canvas(canvas.clone())).map_err(|e| format!("no surface: {e}"))?;
            (instance, surface, adapter)
        } else {
            let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
            desc.backends = wgpu::Backends::GL;
            let instance = wgpu::Instance::new(desc);
            let surface = instance.create_surface(wgpu::SurfaceTarget::Canvas(canvas.clone())).map_err(|e| format!("no surface: {e}"))?;
            let adapter = instance
                .request_adapter(&wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::default(),
                    force_fallback_adapter: false,
                    compatible_surface: Some(&surface),
                    apply_limit_buckets: false,
                })
                .await
                .map_err(|e| format!("no adapter: {e}"))?;
            (instance, surface, adapter)
        };
        let backend = if adapter.get_info().backend == wgpu::Backend::BrowserWebGpu { "WebGPU" } else { "WebGL2" };
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("cadet scene view"),
                required_limits: wgpu::Limits::downlevel_webgl2_defaults().using_resolution(adapter.limits()),
                ..Default::default()
            })
            .await
            .map_err(|e| format!("no device: {e}"))?;
        device.on_uncaptured_error(Arc::new(|e| log::error!("scene view GPU error: {e}")));
        let lost = Arc::new(AtomicBool::new(false));
        let flag = lost.clone();
        device.set_device_lost_callback(move |reason, message| {
            log::warn!("scene view: {backend} device lost ({reason:?}): {message}");
            if !flag.swap(true, Ordering::Relaxed) {
                on_lost();
            }
        });
        let caps = surface.get_capabilities(&adapter);
        let format =
            caps.formats.iter().copied().find(|f| !f.is_srgb()).or_else(|| caps.formats.first().copied()).ok_or("surface has no format")?;
        let srgb = format.is_srgb();
        let config = wgpu::SurfaceConfiguration {
            // COPY_SRC lets the page read a WebGPU canvas back (PNG export, the tests).
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | (caps.usages & wgpu::TextureUsages::COPY_SRC),
            format,
            width: w,
            height: h,
            present_mode: wgpu::PresentMode::Fifo,
            desired_maximum_frame_latency: 2,
            alpha_mode: caps.alpha_modes.first().copied().unwrap_or(wgpu::CompositeAlphaMode::Auto),
            view_formats: vec![],
            color_space: wgpu::SurfaceColorSpace::default(),
        };
        surface.configure(&device, &config);
        log::info!("scene view: {backend}, {format:?}, {:?}", config.alpha_mode);

        let module = device
            .create_shader_module(wgpu::ShaderModuleDescriptor { label: Some("scene"), source: wgpu::ShaderSource::Wgsl(SHADER.into()) });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("heat"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Uniform, has_dynamic_offset: false, min_binding_size: None },
                count: None,
            }],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("scene"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let blend =
            Some(wgpu::ColorTargetState { format, blend: Some(wgpu::BlendState::ALPHA_BLENDING), write_mask: wgpu::ColorWrites::ALL });
        let attributes = wgpu::vertex_attr_array![0 => Float32x2, 1 => Float32x4];
        let vertex_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<Vertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &attributes,
        };
        let pipeline = |label: &str, vs: &str, fs: &str, buffers: &[wgpu::VertexBufferLayout<'_>]| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some(vs),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    buffers: &buffers.iter().cloned().map(Some).collect::<Vec<_>>(),
                },
                primitive: wgpu::PrimitiveState::default(),
                depth_stencil: None,
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some(fs),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    targets: std::slice::from_ref(&blend),
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let geom = pipeline("geometry", "vs_geom", "fs_geom", &[vertex_layout]);
        let heat = pipeline("heat", "vs_heat", "fs_heat", &[]);
        let make_buffer = || {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("heat"),
                size: HEAT_BYTES as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        let heat_buffers = [make_buffer(), make_buffer()];
        let group = |b: &wgpu::Buffer| {
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("heat"),
                layout: &layout,
                entries: &[wgpu::BindGroupEntry { binding: 0, resource: b.as_entire_binding() }],
            })
        };
        let heat_groups = [group(&heat_buffers[0]), group(&heat_buffers[1])];
        let vertices = vertex_buffer(&device, 64 * 1024);
        Ok(Self {
            _instance: instance,
            _adapter: adapter,
            canvas,
            surface,
            device,
            queue,
            config,
            geom,
            heat,
            heat_buffers,
            heat_groups,
            vertices,
            srgb,
            lost,
            backend,
        })
    }

    /// Whether this renderer's device is gone.
    pub fn is_lost(&self) -> bool {
        self.lost.load(Ordering::Relaxed)
    }

    /// Uploads the frame's uniforms and vertices; returns (road vertices, all vertices).
    fn upload(&mut self, frame: &SceneFrame) -> (u32, u32) {
        for (buffer, panel) in self.heat_buffers.iter().zip(&frame.panels) {
            self.queue.write_buffer(buffer, 0, &heat_bytes(panel, self.srgb));
        }
        let vertices: Vec<Vertex> = frame.under.iter().chain(&frame.over).copied().collect();
        let bytes = vertex_bytes(&vertices);
        if bytes.len() as u64 > self.vertices.size() {
            self.vertices = vertex_buffer(&self.device, (bytes.len() as u64).next_power_of_two());
        }
        if !bytes.is_empty() {
            self.queue.write_buffer(&self.vertices, 0, &bytes);
        }
        (frame.under.len() as u32, vertices.len() as u32)
    }

    /// Records the road, the heatmap of both panels, then agents and plans.
    fn encode(&self, encoder: &mut wgpu::CommandEncoder, view: &wgpu::TextureView, (n_under, n_all): (u32, u32)) {
        let [r, g, b] = rgb(PANEL).map(|c| if self.srgb { c.powf(2.2) } else { c });
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("scene"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color { r: f64::from(r), g: f64::from(g), b: f64::from(b), a: 1.0 }),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: None,
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, &self.heat_groups[0], &[]);
        if n_all > 0 {
            pass.set_pipeline(&self.geom);
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            pass.draw(0..n_under, 0..1);
        }
        pass.set_pipeline(&self.heat);
        for group in &self.heat_groups {
            pass.set_bind_group(0, group, &[]);
            pass.draw(0..6, 0..1);
        }
        if n_all > n_under {
            pass.set_pipeline(&self.geom);
            pass.set_bind_group(0, &self.heat_groups[0], &[]);
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            pass.draw(n_under..n_all, 0..1);
        }
    }

    /// Draws one frame; the canvas holds it until the next.
    pub fn render(&mut self, frame: &SceneFrame) -> Result<(), String> {
        if self.is_lost() {
            return Err(String::from("the GPU device is lost"));
        }
        let (w, h) = drawing_size();
        if (w, h) != (self.config.width, self.config.height) {
            self.canvas.set_width(w);
            self.canvas.set_height(h);
            self.config.width = w;
            self.config.height = h;
            self.surface.configure(&self.device, &self.config);
        }
        let counts = self.upload(frame);
        let texture = match self.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(t) | wgpu::CurrentSurfaceTexture::Suboptimal(t) => t,
            other => {
                self.surface.configure(&self.device, &self.config);
                return Err(format!("no surface texture: {other:?}"));
            }
        };
        let view = texture.texture.create_view(&wgpu::TextureViewDescriptor::default());
        let mut encoder = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("scene") });
        self.encode(&mut encoder, &view, counts);
        self.queue.submit([encoder.finish()]);
        self.queue.present(texture);
        Ok(())
    }

    /// Renders `frame` into an offscreen texture of the canvas's size and
    /// reads it back through a buffer: the GPU-side proof that the frame drew
    /// something, where the canvas itself cannot be read (headless
    /// Chromium's SwiftShader WebGPU canvas reads back transparent).
    /// Returns (bytes to wait on, the buffer, row pitch).
    pub fn offscreen(&mut self, frame: &SceneFrame) -> (wgpu::Buffer, u32) {
        let counts = self.upload(frame);
        let (w, h) = (self.config.width, self.config.height);
        let texture = self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("scene readback"),
            size: wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: self.config.format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let pitch = (w * 4).div_ceil(256) * 256;
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("scene readback"),
            size: u64::from(pitch) * u64::from(h),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        let mut encoder = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("scene readback") });
        self.encode(&mut encoder, &view, counts);
        encoder.copy_texture_to_buffer(
            texture.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(pitch), rows_per_image: Some(h) },
            },
            wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
        );
        self.queue.submit([encoder.finish()]);
        (buffer, pitch)
    }

    /// Lets a wgpu-core backend (WebGL2) run map callbacks; a no-op on WebGPU.
    pub fn poll(&self) {
        let _ = self.device.poll(wgpu::PollType::Poll);
    }

    /// Counts the non-background pixels of a mapped readback buffer.
    pub fn count_painted(&self, bytes: &[u8], pitch: u32) -> u32 {
        let bg = rgb(PANEL).map(|c| (if self.srgb { c.powf(2.2) } else { c } * 255.0).round());
        let bgra = matches!(self.config.format, wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Bgra8UnormSrgb);
        let width = self.config.width as usize;
        let mut painted = 0;
        for row in bytes.chunks_exact(pitch as usize) {
            for px in row[..width * 4].chunks_exact(4) {
                let rgb = if bgra { [px[2], px[1], px[0]] } else { [px[0], px[1], px[2]] };
                if rgb.iter().zip(bg).any(|(&c, want)| (f32::from(c) - want).abs() > 6.0) {
                    painted += 1;
                }
            }
        }
        painted
    }

    /// Pixels of the canvas (sampled at a quarter of its size) that differ
    /// from the clear colour: the proof that this frame drew something.
    /// Call right after `render`, in the same task: a WebGPU canvas reads
    /// back as transparent once its frame is presented.
    pub fn painted_pixels(&self) -> Option<u32> {
        use wasm_bindgen::JsCast;
        let (w, h) = (self.canvas.width() / 4, self.canvas.height() / 4);
        let doc = web_sys::window()?.document()?;
        let probe: web_sys::HtmlCanvasElement = doc.create_element("canvas").ok()?.dyn_into().ok()?;
        probe.set_width(w);
        probe.set_height(h);
        let ctx: web_sys::CanvasRenderingContext2d = probe.get_context("2d").ok()??.dyn_into().ok()?;
        ctx.draw_image_with_html_canvas_element_and_dw_and_dh(&self.canvas, 0.0, 0.0, f64::from(w), f64::from(h)).ok()?;
        let data = ctx.get_image_data(0.0, 0.0, f64::from(w), f64::from(h)).ok()?.data();
        let bg = rgb(PANEL).map(|c| (c * 255.0).round());
        let painted = data.chunks_exact(4).filter(|p| p[3] > 0 && (0..3).any(|k| (f32::from(p[k]) - bg[k]).abs() > 6.0)).count();
        Some(painted as u32)
    }

    /// The canvas as a PNG data URL (call right after `render`, in the same task).
    pub fn png_data_url(&self) -> Option<String> {
        self.canvas.to_data_url_with_type("image/png").ok()
    }
}
