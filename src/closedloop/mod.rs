//! Worlds meet the drone: the one module that imports both the simulator and the flight's control
//! code. [`source`] streams a world's rendered front camera as the simulator's H.264 video;
//! [`eval`] flies complete headless flights faster than real time (pure in-process loop:
//! `SimDrone` kinematics in virtual time, render, preprocess, policy, the same `Controller` and
//! `Arbiter` as `fly`); [`record`] writes equirect recordings along recovery paths with a dataset
//! manifest, and top-down map and trajectory plots.

pub mod eval;
pub mod record;
pub mod source;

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
