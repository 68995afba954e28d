//! The spec service: the observation layout, command limits and rates a
//! client builds its spaces from, for any credential of the server.

use std::sync::Arc;

use tonic::{Request, Response, Status};
use towline_proto::v1 as pb;
use towline_proto::v1::spec_server::Spec;

use crate::host::registry::Host;
use crate::world::observe::{GRID_CHANNELS, GRID_CHANNEL_NAMES, GRID_RESOLUTION, GRID_SIZE, VECTOR_DIM, VECTOR_FIELDS};
use crate::world::params::SimParams;
use crate::world::randomize::{PRIVILEGED_GLOBAL_FIELDS, PRIVILEGED_PER_ROBOT_FIELDS};
use crate::world::scenario::{MAX_TEAM, NAMED};

/// How packed grids and grid runs are laid out (docs/protocol.md).
const GRID_LAYOUT: &str = "Observation.grids: channels x size x size cells, channel-major then row-major, \
packed 8 cells per byte, least significant bit first; row 0 ahead, column 0 left. \
BatchState.grid_runs: 3 bytes a run of set cells [channel * size + row, first column, length].";

/// The spec service.
pub struct SpecService {
    host: Arc<Host>,
}

impl SpecService {
    /// Over `host` (for its limits).
    pub fn new(host: Arc<Host>) -> Self {
        Self { host }
    }
}

/// The spec of a server with `host`'s limits.
pub fn spec(host: &Host) -> pb::GetSpecResponse {
    let p = SimParams::default();
    let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect();
    pb::GetSpecResponse {
        vector_dim: VECTOR_DIM as u32,
        vector_fields: names(&VECTOR_FIELDS),
        grid_channels: GRID_CHANNELS as u32,
        grid_channel_names: names(&GRID_CHANNEL_NAMES),
        grid_size: GRID_SIZE as u32,
        grid_resolution: GRID_RESOLUTION,
        grid_layout: GRID_LAYOUT.into(),
        command_low: Some(pb::Twist {
            forward: -p.max_backward_speed,
            lateral: -p.max_lateral_speed,
            yaw_rate: -p.max_yaw_rate,
        }),
        command_high: Some(pb::Twist {
            forward: p.max_forward_speed,
            lateral: p.max_lateral_speed,
            yaw_rate: p.max_yaw_rate,
        }),
        default_control_rate_hz: 1.0 / p.control_dt,
        max_robots: MAX_TEAM,
        scenarios: names(&NAMED),
        privileged_global: names(&PRIVILEGED_GLOBAL_FIELDS),
        privileged_per_robot: names(&PRIVILEGED_PER_ROBOT_FIELDS),
        max_batch_episodes: host.limits().max_batch_episodes as u32,
        max_message_bytes: host.limits().max_message_bytes as u64,
    }
}

#[tonic::async_trait]
impl Spec for SpecService {
    async fn get_spec(&self, _: Request<pb::GetSpecRequest>) -> Result<Response<pb::GetSpecResponse>, Status> {
        Ok(Response::new(spec(&self.host)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spec_states_the_layout_and_limits_the_world_uses() {
        let s = spec(&Host::new(
            crate::host::registry::ServerTokens::generate(),
            Default::default(),
            None,
        ));
        assert_eq!((s.vector_dim, s.vector_fields.len()), (10, 10));
        assert_eq!((s.grid_channels, s.grid_size), (3, 57));
        assert_eq!(s.grid_channel_names, ["load", "obstacles_and_walls", "teammates"]);
        assert!((s.grid_resolution - 0.06).abs() < 1e-7);
        let (lo, hi) = (s.command_low.unwrap(), s.command_high.unwrap());
        assert_eq!((lo.forward, lo.lateral, lo.yaw_rate), (-0.3, -0.3, -1.0));
        assert_eq!((hi.forward, hi.lateral, hi.yaw_rate), (0.6, 0.3, 1.0));
        assert!((s.default_control_rate_hz - 10.0).abs() < 1e-4);
        assert_eq!((s.max_robots, s.max_batch_episodes), (12, 1024));
        assert_eq!(s.privileged_global.len() + 3 * s.privileged_per_robot.len(), 4 + 5 * 3);
        assert!(s.scenarios.iter().any(|n| n == "u-turn"));
    }
}
