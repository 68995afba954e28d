//! Per-episode domain randomization: draws the dynamics of one episode from
//! [`RandomizationParams`], and lays them out as the critic's privileged state.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::params::{RandomizationParams, Range};

pub use towline_core::rng::WorldRng;

/// Independent random streams of one episode, derived from its seed, so that
/// e.g. drawing observation noise never changes the map of the same seed.
#[derive(Clone, Copy, Debug)]
pub enum Stream {
    /// Map and start-state generation.
    Map = 1,
    /// Dynamics randomization.
    Dynamics = 2,
    /// Observation noise.
    Noise = 3,
    /// Runtime events (placement of added robots).
    Events = 4,
}

/// A generator for one stream of an episode seed.
pub fn rng_for(seed: u64, stream: Stream) -> WorldRng {
    use rand::SeedableRng;
    // SplitMix-style mixing keeps nearby seeds' streams unrelated.
    let mut z = seed
        .wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(stream as u64 + 1))
        .wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z ^= z >> 31;
    WorldRng::seed_from_u64(z)
}

/// Draws one value from `range` (the low bound when the range is a point).
pub fn draw(rng: &mut WorldRng, range: Range) -> f32 {
    if range.hi > range.lo {
        rng.random_range(range.lo..=range.hi)
    } else {
        range.lo
    }
}

/// The randomized dynamics of one robot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotDynamics {
    /// Linear velocity-tracking proportional gain (1/s).
    pub kp_linear: f32,
    /// Linear velocity-tracking derivative gain (dimensionless).
    pub kd_linear: f32,
    /// Yaw-rate tracking proportional gain (1/s).
    pub kp_yaw: f32,
    /// Yaw-rate tracking derivative gain (dimensionless).
    pub kd_yaw: f32,
    /// Length of this robot's cable (m).
    pub cable_length: f32,
}

impl RobotDynamics {
    /// Draws one robot's dynamics.
    pub fn draw(rng: &mut WorldRng, p: &RandomizationParams) -> Self {
        Self {
            kp_linear: draw(rng, p.kp_linear),
            kd_linear: draw(rng, p.kd_linear),
            kp_yaw: draw(rng, p.kp_yaw),
            kd_yaw: draw(rng, p.kd_yaw),
            cable_length: draw(rng, p.cable_length),
        }
    }
}

/// The randomized values of the whole episode that are not per robot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoadDynamics {
    /// Load–ground Coulomb friction coefficient μ.
    pub friction: f32,
    /// Load mass (kg) at the start of the episode.
    pub load_mass: f32,
    /// Standard deviation of observation noise on positions (m).
    pub obs_noise: f32,
}

impl LoadDynamics {
    /// Draws the episode-wide values for a team of `robots` whose robots can
    /// each pull with at most `max_force` N, under gravity `gravity`.
    pub fn draw(rng: &mut WorldRng, p: &RandomizationParams, robots: usize, max_force: f32, gravity: f32) -> Self {
        let friction = draw(rng, p.friction);
        let mut mass = p.load_mass;
        if p.feasible_force_margin > 0.0 && friction > 0.0 {
            let cap = robots as f32 * max_force / (p.feasible_force_margin * friction * gravity);
            mass.hi = mass.hi.min(cap).max(mass.lo.min(cap));
            mass.lo = mass.lo.min(mass.hi);
        }
        Self {
            friction,
            load_mass: draw(rng, mass),
            obs_noise: draw(rng, p.obs_noise),
        }
    }
}

/// Privileged values per robot in the critic's state:
/// `[kp_linear, kd_linear, kp_yaw, kd_yaw, cable_length]`.
pub const PRIVILEGED_PER_ROBOT: usize = 5;
/// Episode-wide privileged values in the critic's state:
/// `[friction, load_mass, obs_noise, t / T_max]`.
pub const PRIVILEGED_GLOBAL: usize = 4;

/// The names of [`PRIVILEGED_GLOBAL`]'s values, in order.
pub const PRIVILEGED_GLOBAL_FIELDS: [&str; PRIVILEGED_GLOBAL] =
    ["friction", "load_mass_kg", "obs_noise_m", "time_over_t_max"];
/// The names of [`PRIVILEGED_PER_ROBOT`]'s values, in order.
pub const PRIVILEGED_PER_ROBOT_FIELDS: [&str; PRIVILEGED_PER_ROBOT] =
    ["kp_linear", "kd_linear", "kp_yaw", "kd_yaw", "cable_length_m"];

/// Size of the privileged part of the critic's state for a team of `n`.
pub fn privileged_len(n: usize) -> usize {
    PRIVILEGED_GLOBAL + PRIVILEGED_PER_ROBOT * n
}
