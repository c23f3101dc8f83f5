//! A world's front camera as the simulator's video: [`WorldSource`] renders the view at the
//! drone's pose (at `1/scale` of 960x720, then nearest-neighbour enlarged: rendering plus x264
//! `ultrafast` at full size does not leave margin on one core), encodes it like the drone's stream
//! and cuts it into datagrams.

use std::sync::Arc;

use crate::sim::video::{FrameSource, VideoSource};
use crate::sim::Pose;
use crate::video::encode::{packetize_tello, EncoderConfig, H264Encoder};
use crate::world::render::{perspective, upscale};
use crate::world::World;

/// Settings of [`WorldSource`].
#[derive(Debug, Clone, PartialEq)]
pub struct WorldSourceConfig {
    /// Camera horizontal FOV, degrees.
    pub hfov_deg: f32,
    /// Render at 1/scale of the stream size (1 = full 960x720).
    pub scale: usize,
    /// The stream (size, rate, GOP...).
    pub encoder: EncoderConfig,
}

impl Default for WorldSourceConfig {
    fn default() -> Self {
        WorldSourceConfig {
            hfov_deg: crate::world::TELLO_HFOV_DEG,
            scale: 2,
            encoder: EncoderConfig::default(),
        }
    }
}

/// Renders and encodes a world's front camera.
pub struct WorldSource {
    world: Arc<World>,
    cfg: WorldSourceConfig,
    enc: H264Encoder,
}

impl WorldSource {
    /// Opens the encoder (call on the thread that will use it).
    pub fn new(world: Arc<World>, cfg: WorldSourceConfig) -> Result<WorldSource, String> {
        let s = cfg.scale.max(1) as u32;
        if !cfg.encoder.width.is_multiple_of(2 * s) || !cfg.encoder.height.is_multiple_of(2 * s) {
            return Err(format!(
                "stream {}x{} is not divisible by 2x the scale {s}",
                cfg.encoder.width, cfg.encoder.height
            ));
        }
        let enc = H264Encoder::new(cfg.encoder.clone()).map_err(|e| crate::exit::causes(&e))?;
        Ok(WorldSource { world, cfg, enc })
    }

    /// The RGB picture at `pose`, full stream size.
    pub fn picture(&self, pose: Pose) -> Vec<u8> {
        let s = self.cfg.scale.max(1);
        let (w, h) = (
            self.cfg.encoder.width as usize,
            self.cfg.encoder.height as usize,
        );
        let small = perspective(
            &self.world,
            &super::camera(pose),
            w / s,
            h / s,
            self.cfg.hfov_deg,
        );
        if s == 1 {
            small
        } else {
            upscale(&small, w / s, h / s, s)
        }
    }
}

impl FrameSource for WorldSource {
    fn frame(&mut self, _index: u64, pose: Pose) -> Result<Vec<Vec<u8>>, String> {
        let rgb = self.picture(pose);
        let (w, h) = (self.cfg.encoder.width, self.cfg.encoder.height);
        let au = self
            .enc
            .encode_rgb(&rgb, w, h)
            .map_err(|e| crate::exit::causes(&e))?;
        Ok(packetize_tello(&au).map(<[u8]>::to_vec).collect())
    }

    fn fps(&self) -> f64 {
        f64::from(self.cfg.encoder.fps.max(1))
    }
}

/// A world's camera as a [`VideoSource`] for the simulator.
pub fn world_source(world: Arc<World>, cfg: WorldSourceConfig) -> VideoSource {
    Box::new(move || WorldSource::new(world, cfg).map(|s| Box::new(s) as Box<dyn FrameSource>))
}
