//! The zenoh side of the real world: one session, a subscriber per pose key
//! keeping the latest pose of every body, and a publisher task that sends
//! commands without blocking the episode's tick.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::config::ZenohConfig;
use super::wire;
use crate::world::geometry::Pose2;

/// The latest pose of one body.
#[derive(Clone, Copy, Debug)]
struct Seen {
    pose: Pose2,
    at: Instant,
}

/// Latest poses by key.
type PoseTable = Arc<Mutex<HashMap<String, Seen>>>;

/// A zenoh session carrying mocap poses in and commands out.
pub struct MocapLink {
    session: zenoh::Session,
    poses: PoseTable,
    out: tokio::sync::mpsc::UnboundedSender<(String, Vec<u8>)>,
    rejected: Arc<AtomicU64>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

/// The zenoh configuration for `z`, in peer mode.
pub fn zenoh_config(z: &ZenohConfig) -> Result<zenoh::Config, String> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| format!("zenoh config {key}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    let list = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    set(&mut c, "listen/endpoints", list(&z.listen))?;
    set(&mut c, "connect/endpoints", list(&z.connect))?;
    set(&mut c, "scouting/multicast/enabled", z.multicast_scouting.to_string())?;
    Ok(c)
}

impl MocapLink {
    /// Opens the session and subscribes to `pose_keys` (poses in any other
    /// frame than `frame` are dropped and counted).
    pub async fn open(z: &ZenohConfig, pose_keys: &[String], frame: &str) -> Result<Arc<Self>, String> {
        let session = zenoh::open(zenoh_config(z)?)
            .await
            .map_err(|e| format!("opening the zenoh session: {e}"))?;
        let poses: PoseTable = Arc::new(Mutex::new(HashMap::new()));
        let rejected = Arc::new(AtomicU64::new(0));
        let mut subscribers = Vec::new();
        for key in pose_keys {
            let (table, bad, k, frame) = (poses.clone(), rejected.clone(), key.clone(), frame.to_string());
            let sub = session
                .declare_subscriber(key.as_str())
                .callback(move |sample| {
                    let bytes = sample.payload().to_bytes();
                    match wire::decode_pose(&bytes) {
                        Ok((pose, f)) if f == frame || f.is_empty() => {
                            let seen = Seen {
                                pose,
                                at: Instant::now(),
                            };
                            table.lock().unwrap_or_else(|p| p.into_inner()).insert(k.clone(), seen);
                        }
                        _ => {
                            bad.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                })
                .await
                .map_err(|e| format!("subscribing to {key}: {e}"))?;
            subscribers.push(sub);
        }
        let (out, mut queue) = tokio::sync::mpsc::unbounded_channel::<(String, Vec<u8>)>();
        let publisher = session.clone();
        tokio::spawn(async move {
            while let Some((key, bytes)) = queue.recv().await {
                if let Err(e) = publisher.put(key.as_str(), bytes).await {
                    eprintln!("towline: publishing {key}: {e}");
                }
            }
        });
        Ok(Arc::new(Self {
            session,
            poses,
            out,
            rejected,
            _subscribers: subscribers,
        }))
    }

    /// The latest pose under `key` and its age.
    pub fn pose(&self, key: &str) -> Option<(Pose2, Duration)> {
        let table = self.poses.lock().unwrap_or_else(|p| p.into_inner());
        table.get(key).map(|s| (s.pose, s.at.elapsed()))
    }

    /// Sends `bytes` on `key` (queued; never blocks).
    pub fn publish(&self, key: String, bytes: Vec<u8>) {
        let _ = self.out.send((key, bytes));
    }

    /// Pose messages dropped so far (undecodable, non-finite, or in another frame).
    pub fn rejected(&self) -> u64 {
        self.rejected.load(Ordering::Relaxed)
    }

    /// The session (for the fake robots' own subscriptions).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }
}
