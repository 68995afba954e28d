//! Hosting episodes for remote agents and trainers, independent of the wire:
//! the registry of episodes and batches ([`registry::Host`]), credentials
//! ([`credentials`]), the per-episode clock that ticks a hosted episode
//! ([`hosted`]), training batches ([`training`]) and replay files
//! ([`replay`]). The gRPC layer ([`crate::grpc`]) only decodes, calls in
//! here and maps [`HostError`] to a status.

pub mod credentials;
pub mod hosted;
pub mod registry;
pub mod replay;
pub mod training;

use serde::{Deserialize, Serialize};

/// An episode hosted by a server. Printed as `ep-N`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct EpisodeId(pub u64);

impl std::fmt::Display for EpisodeId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ep-{}", self.0)
    }
}

impl std::str::FromStr for EpisodeId {
    type Err = HostError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        s.strip_prefix("ep-")
            .and_then(|n| n.parse().ok())
            .map(EpisodeId)
            .ok_or_else(|| HostError::InvalidArgument {
                field: "episode_id".into(),
                problem: format!("{} is not an episode id (ep-N)", quoted(s)),
            })
    }
}

/// `s` quoted for an error message, cut after 40 characters.
pub fn quoted(s: &str) -> String {
    let mut chars = s.chars();
    let head: String = chars.by_ref().take(40).collect();
    if chars.next().is_some() {
        format!("{head:?}… ({} bytes)", s.len())
    } else {
        format!("{head:?}")
    }
}

/// A training batch hosted by a server. Printed as `batch-N`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct BatchId(pub u64);

impl std::fmt::Display for BatchId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "batch-{}", self.0)
    }
}

impl std::str::FromStr for BatchId {
    type Err = HostError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        s.strip_prefix("batch-")
            .and_then(|n| n.parse().ok())
            .map(BatchId)
            .ok_or_else(|| HostError::InvalidArgument {
                field: "batch_id".into(),
                problem: format!("{} is not a batch id (batch-N)", quoted(s)),
            })
    }
}

/// What went wrong in a hosting call. Each variant maps to one gRPC code.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HostError {
    /// A request field is invalid (INVALID_ARGUMENT).
    #[error("{field}: {problem}")]
    InvalidArgument {
        /// The field path.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// No such episode, batch or robot (NOT_FOUND).
    #[error("{0}")]
    NotFound(String),
    /// A credential of another plane or seat (PERMISSION_DENIED).
    #[error("{0}")]
    PermissionDenied(String),
    /// Missing or unknown credential (UNAUTHENTICATED).
    #[error("{0}")]
    Unauthenticated(String),
    /// The seat already has a connected stream (ALREADY_EXISTS).
    #[error("{0}")]
    AlreadyConnected(String),
    /// A server limit is reached (RESOURCE_EXHAUSTED).
    #[error("{0}")]
    ResourceExhausted(String),
    /// The episode is not in a state for this call (FAILED_PRECONDITION).
    #[error("{0}")]
    FailedPrecondition(String),
    /// A bug, contained to one episode (INTERNAL).
    #[error("{0}")]
    Internal(String),
}

/// An episode that could not be built, as the request field it is about:
/// the team size for a team the scenario has no room for, the config's own
/// field path for a bad config, else the scenario.
pub fn episode_refused(e: crate::world::EpisodeError) -> HostError {
    use crate::world::map::MapError;
    use crate::world::EpisodeError;
    let (field, problem) = match e {
        EpisodeError::InvalidConfig { field, problem } => (field, problem),
        EpisodeError::Map(m @ (MapError::TooManyRobots { .. } | MapError::NoRobots)) => {
            let text = m.to_string();
            (
                "robots".into(),
                text.strip_prefix("robots: ").unwrap_or(&text).to_string(),
            )
        }
        other => ("scenario".into(), other.to_string()),
    };
    HostError::InvalidArgument { field, problem }
}
