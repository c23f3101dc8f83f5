//! Worlds meet the drone: the one module that imports both the simulator and the flight core.
//! [`source`] streams a world's rendered front camera as the simulator's H.264 video; [`stack`]
//! is the flight core without sockets: the same `control::flight::Flight` and command `Session`
//! as `fly`, wired to a `SimDrone` in virtual time; [`eval`] (`sim-eval`) flies complete
//! headless flights on it faster than real time (render, preprocess, a policy behind the
//! `Steer` trait, latency and drift) and can collect the pictures it saw as view sets
//! ([`crate::viewset`]); [`record`] writes equirect recordings along recovery paths with a
//! dataset manifest, and top-down map and trajectory plots.

pub mod eval;
pub mod record;
pub mod source;
pub mod stack;

use std::sync::Arc;

use crate::sim::{Collider, Pose};
use crate::world::World;

/// Radius of the simulated Tello with prop guards, cm (it is about 18 cm across).
pub const DRONE_RADIUS_CM: f32 = 10.0;

/// Height the Tello hovers at after takeoff, cm.
pub const FLIGHT_HEIGHT_CM: f32 = 80.0;

/// The wall check for [`crate::sim::SimDrone::set_collider`]: a drone disc of `radius` cm swept
/// from one pose to the next.
pub fn world_collider(world: Arc<World>, radius: f32) -> Collider {
    Collider(Box::new(move |a: Pose, b: Pose| {
        world.sweep_collides([a.x, a.y], [b.x, b.y], radius)
    }))
}

/// The world's start as a simulator pose (on the ground).
pub fn start_pose(world: &World) -> Pose {
    Pose {
        x: world.start.x,
        y: world.start.y,
        z: 0.0,
        yaw: crate::sim::drone::wrap_deg(world.start.yaw),
    }
}

/// The camera for a simulator pose (on the ground the lens is still a few cm up).
pub fn camera(p: Pose) -> crate::world::Camera {
    crate::world::Camera {
        x: p.x,
        y: p.y,
        z: p.z.max(8.0),
        yaw: p.yaw,
    }
}

/// Errors of [`bench()`].
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// World generation failed.
    #[error(transparent)]
    World(#[from] crate::world::WorldError),
    /// The encoder failed.
    #[error("encoder: {0}")]
    Encode(String),
}

/// Render and encode throughput, frames per second on the calling thread.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchReport {
    /// World seed.
    pub seed: u64,
    /// Frames per measurement.
    pub frames: usize,
    /// World generation, ms.
    pub generate_ms: f64,
    /// Equirect 1024x512.
    pub equirect_1024_fps: f64,
    /// Front camera rendered at the full 960x720.
    pub front_960_fps: f64,
    /// Front camera at 480x360 enlarged to 960x720 (the simulator's default).
    pub front_480_up_fps: f64,
    /// The network's 101x101 centre view (2x2 supersampled).
    pub model_view_fps: f64,
    /// x264 ultrafast encode of 960x720 only.
    pub encode_fps: f64,
    /// The simulator's whole per-frame work: render at 480x360, enlarge, encode, packetize.
    pub source_fps: f64,
    /// The same at full 960x720 render.
    pub source_full_fps: f64,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "world {} ({} frames each, one thread; generation {:.1} ms)",
            self.seed, self.frames, self.generate_ms
        )?;
        writeln!(
            f,
            "  equirect 1024x512            {:7.1} fps",
            self.equirect_1024_fps
        )?;
        writeln!(
            f,
            "  front 960x720 (full render)  {:7.1} fps",
            self.front_960_fps
        )?;
        writeln!(
            f,
            "  front 480x360 -> 960x720     {:7.1} fps",
            self.front_480_up_fps
        )?;
        writeln!(
            f,
            "  model view 101x101 (ss 2)    {:7.1} fps",
            self.model_view_fps
        )?;
        writeln!(
            f,
            "  x264 encode 960x720          {:7.1} fps",
            self.encode_fps
        )?;
        writeln!(
            f,
            "  sim video (480 render+enc)   {:7.1} fps",
            self.source_fps
        )?;
        write!(
            f,
            "  sim video (960 render+enc)   {:7.1} fps",
            self.source_full_fps
        )
    }
}

/// Measures the renderers and the simulator's video work along a world's recovery path.
pub fn bench(seed: u64, frames: usize) -> Result<BenchReport, BenchError> {
    use crate::world::render;
    use std::time::Instant;
    let t = Instant::now();
    let world = Arc::new(World::generate(seed)?);
    let generate_ms = t.elapsed().as_secs_f64() * 1e3;
    let len = world.path.length();
    let pose = |k: usize| {
        let s = len * k as f32 / frames as f32;
        let p = world.path.point_at(s);
        Pose {
            x: p[0],
            y: p[1],
            z: FLIGHT_HEIGHT_CM,
            yaw: world.path.heading_at(s),
        }
    };
    let rate = |f: &mut dyn FnMut(usize) -> Result<usize, BenchError>| -> Result<f64, BenchError> {
        let t = Instant::now();
        let mut sink = 0usize;
        for k in 0..frames {
            sink = sink.wrapping_add(f(k)?);
        }
        let secs = t.elapsed().as_secs_f64();
        std::hint::black_box(sink);
        Ok(frames as f64 / secs.max(1e-9))
    };
    let hfov = crate::world::TELLO_HFOV_DEG;
    let equirect_1024_fps =
        rate(&mut |k| Ok(render::equirect(&world, &camera(pose(k)), 1024, 512).len()))?;
    let front_960_fps =
        rate(&mut |k| Ok(render::perspective(&world, &camera(pose(k)), 960, 720, hfov).len()))?;
    let front_480_up_fps = rate(&mut |k| {
        let s = render::perspective(&world, &camera(pose(k)), 480, 360, hfov);
        Ok(render::upscale(&s, 480, 360, 2).len())
    })?;
    let model_view_fps =
        rate(&mut |k| Ok(render::model_view(&world, &camera(pose(k)), hfov, 101, 2).len()))?;
    let enc_cfg = crate::video::encode::EncoderConfig::default();
    let pictures: Vec<Vec<u8>> = (0..frames.min(30))
        .map(|k| {
            let s = render::perspective(&world, &camera(pose(k)), 480, 360, hfov);
            render::upscale(&s, 480, 360, 2)
        })
        .collect();
    let mut enc = crate::video::encode::H264Encoder::new(enc_cfg.clone())
        .map_err(|e| BenchError::Encode(crate::exit::causes(&e)))?;
    let encode_fps = rate(&mut |k| {
        let pic = &pictures[k % pictures.len()];
        enc.encode_rgb(pic, 960, 720)
            .map(|au| au.len())
            .map_err(|e| BenchError::Encode(crate::exit::causes(&e)))
    })?;
    let run_source = |scale: usize| -> Result<f64, BenchError> {
        use crate::sim::video::FrameSource;
        let mut src = source::WorldSource::new(
            world.clone(),
            source::WorldSourceConfig {
                scale,
                ..source::WorldSourceConfig::default()
            },
        )
        .map_err(BenchError::Encode)?;
        rate(&mut |k| {
            src.frame(k as u64, pose(k))
                .map(|d| d.len())
                .map_err(BenchError::Encode)
        })
    };
    let source_fps = run_source(2)?;
    let source_full_fps = run_source(1)?;
    Ok(BenchReport {
        seed,
        frames,
        generate_ms,
        equirect_1024_fps,
        front_960_fps,
        front_480_up_fps,
        model_view_fps,
        encode_fps,
        source_fps,
        source_full_fps,
    })
}
