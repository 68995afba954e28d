//! What a proxy does to the bytes: steady faults and scheduled windows.

use std::time::Duration;

use serde::{Deserialize, Serialize};

/// A scheduled fault.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WindowKind {
    /// Bytes are held and delivered, in order, when the window ends (a
    /// congested or paused link: TCP retransmits, nothing is lost).
    Stall,
    /// Bytes are dropped, and every connection open at the window's end is
    /// reset (a link that went dark until the peers gave up).
    Blackhole,
    /// Every open connection is reset (RST) at the window's start; the
    /// window's length is ignored. New connections are accepted after it.
    Reset,
}

/// One fault on the schedule, `[from, from + length)` after the proxy starts.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Window {
    /// What happens.
    pub kind: WindowKind,
    /// Seconds after the proxy's start.
    pub from_s: f64,
    /// Seconds it lasts (0 for resets).
    pub length_s: f64,
}

impl Window {
    /// Whether `t` (since start) falls inside the window.
    pub fn contains(&self, t: Duration) -> bool {
        let t = t.as_secs_f64();
        t >= self.from_s && t < self.from_s + self.length_s
    }

    /// The window's end, since the proxy's start.
    pub fn end(&self) -> Duration {
        Duration::from_secs_f64(self.from_s + self.length_s)
    }
}

/// A bad fault description.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// The text could not be read.
    #[error("{field}: {problem}")]
    Invalid {
        /// Which part.
        field: String,
        /// What is wrong.
        problem: String,
    },
}

/// Everything a proxy does to its connections.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FaultPlan {
    /// Added one-way delay per chunk, each direction (ms).
    pub latency_ms: f64,
    /// Uniform extra delay in [0, jitter] per chunk (ms); order is kept.
    pub jitter_ms: f64,
    /// Bytes per second each direction; 0 = unlimited.
    pub bandwidth_bytes_per_s: u64,
    /// Scheduled windows.
    pub windows: Vec<Window>,
    /// Seed of the jitter draws.
    pub seed: u64,
}

impl FaultPlan {
    /// Checks every value, naming the first bad one.
    pub fn validate(&self) -> Result<(), PlanError> {
        let bad = |field: &str, problem: String| {
            Err(PlanError::Invalid {
                field: field.into(),
                problem,
            })
        };
        for (field, v) in [("latency_ms", self.latency_ms), ("jitter_ms", self.jitter_ms)] {
            if !v.is_finite() || !(0.0..=600_000.0).contains(&v) {
                return bad(field, format!("{v} is not in [0, 600000] ms"));
            }
        }
        for (k, w) in self.windows.iter().enumerate() {
            for (name, v) in [("from_s", w.from_s), ("length_s", w.length_s)] {
                if !v.is_finite() || v < 0.0 {
                    return bad(&format!("windows[{k}].{name}"), format!("{v} is not a time ≥ 0"));
                }
            }
        }
        Ok(())
    }

    /// Parses one window, `KIND@FROM+LENGTH` in seconds (`stall@5+2`,
    /// `blackhole@10+3`, `reset@4`).
    pub fn parse_window(text: &str) -> Result<Window, PlanError> {
        let invalid = |problem: String| PlanError::Invalid {
            field: format!("fault '{text}'"),
            problem,
        };
        let (kind, when) = text
            .split_once('@')
            .ok_or_else(|| invalid("expected KIND@FROM[+LENGTH], e.g. stall@5+2".into()))?;
        let kind = match kind {
            "stall" => WindowKind::Stall,
            "blackhole" => WindowKind::Blackhole,
            "reset" => WindowKind::Reset,
            other => return Err(invalid(format!("unknown fault '{other}' (stall, blackhole, reset)"))),
        };
        let (from, length) = when.split_once('+').unwrap_or((when, "0"));
        let num = |s: &str| -> Result<f64, PlanError> {
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .ok_or_else(|| invalid(format!("'{s}' is not a number of seconds ≥ 0")))
        };
        let w = Window {
            kind,
            from_s: num(from)?,
            length_s: num(length)?,
        };
        if kind != WindowKind::Reset && w.length_s == 0.0 {
            return Err(invalid("a stall or blackhole needs a length (+SECONDS)".into()));
        }
        Ok(w)
    }

    /// The windows of `kind` containing `t`.
    pub(crate) fn active(&self, kind: WindowKind, t: Duration) -> Option<&Window> {
        self.windows.iter().find(|w| w.kind == kind && w.contains(t))
    }

    /// Instants (since start) at which every connection is reset: each
    /// reset's start and each blackhole's end, sorted.
    pub(crate) fn reset_times(&self) -> Vec<Duration> {
        let mut t: Vec<Duration> = self
            .windows
            .iter()
            .map(|w| match w.kind {
                WindowKind::Reset => Duration::from_secs_f64(w.from_s),
                _ => w.end(),
            })
            .zip(&self.windows)
            .filter(|(_, w)| w.kind != WindowKind::Stall)
            .map(|(t, _)| t)
            .collect();
        t.sort();
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_parse_and_bad_ones_name_the_problem() {
        let w = FaultPlan::parse_window("stall@5+2").unwrap();
        assert_eq!((w.kind, w.from_s, w.length_s), (WindowKind::Stall, 5.0, 2.0));
        assert!(w.contains(Duration::from_secs_f64(6.9)) && !w.contains(Duration::from_secs(7)));
        let r = FaultPlan::parse_window("reset@4").unwrap();
        assert_eq!((r.kind, r.from_s), (WindowKind::Reset, 4.0));
        let e = FaultPlan::parse_window("melt@1+1").unwrap_err().to_string();
        assert!(e.contains("unknown fault 'melt'"), "{e}");
        let e = FaultPlan::parse_window("stall@1").unwrap_err().to_string();
        assert!(e.contains("needs a length"), "{e}");
        let e = FaultPlan::parse_window("stall@x+1").unwrap_err().to_string();
        assert!(e.contains("'x' is not a number"), "{e}");
    }

    #[test]
    fn resets_happen_at_reset_starts_and_blackhole_ends() {
        let plan = FaultPlan {
            windows: vec![
                FaultPlan::parse_window("blackhole@10+3").unwrap(),
                FaultPlan::parse_window("stall@1+1").unwrap(),
                FaultPlan::parse_window("reset@4").unwrap(),
            ],
            ..FaultPlan::default()
        };
        assert_eq!(
            plan.reset_times(),
            vec![Duration::from_secs(4), Duration::from_secs(13)]
        );
        let bad = FaultPlan {
            latency_ms: f64::NAN,
            ..FaultPlan::default()
        };
        assert!(bad.validate().unwrap_err().to_string().starts_with("latency_ms:"));
    }
}
