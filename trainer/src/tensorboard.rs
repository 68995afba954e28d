//! TensorBoard event files, written directly: TFRecord framing (length,
//! masked CRC-32C, payload, masked CRC-32C) around `tensorflow.Event`
//! protos with scalar summaries. Open a run folder with `tensorboard
//! --logdir runs/`.

use std::io::Write;
use std::path::{Path, PathBuf};

use prost::Message;

/// `tensorflow.Event` (the fields a scalar log needs).
#[derive(Clone, PartialEq, prost::Message)]
pub struct Event {
    /// Seconds since the epoch.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// Global step.
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// Set on the first event of a file: "brain.Event:2".
    #[prost(string, optional, tag = "3")]
    pub file_version: Option<String>,
    /// Scalars.
    #[prost(message, optional, tag = "5")]
    pub summary: Option<Summary>,
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Summary {
    /// Values.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value` with a simple scalar.
#[derive(Clone, PartialEq, prost::Message)]
pub struct SummaryValue {
    /// Metric name, e.g. `charts/success_rate`.
    #[prost(string, tag = "1")]
    pub tag: String,
    /// The scalar.
    #[prost(float, tag = "2")]
    pub simple_value: f32,
}

/// CRC-32C (Castagnoli), bitwise: event files are small.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn masked(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// An open event file.
pub struct EventWriter {
    file: std::fs::File,
    /// Its path.
    pub path: PathBuf,
}

impl EventWriter {
    /// Creates `dir/events.out.tfevents.<seconds>.towline` with its header event.
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        let now = wall_time();
        let path = dir.join(format!("events.out.tfevents.{}.towline", now as u64));
        let file = std::fs::OpenOptions::new().create(true).append(true).open(&path)?;
        let mut w = Self { file, path };
        w.write(&Event {
            wall_time: now,
            step: 0,
            file_version: Some("brain.Event:2".into()),
            summary: None,
        })?;
        Ok(w)
    }

    fn write(&mut self, event: &Event) -> std::io::Result<()> {
        let data = event.encode_to_vec();
        let len = (data.len() as u64).to_le_bytes();
        let mut rec = Vec::with_capacity(data.len() + 16);
        rec.extend_from_slice(&len);
        rec.extend_from_slice(&masked(crc32c(&len)).to_le_bytes());
        rec.extend_from_slice(&data);
        rec.extend_from_slice(&masked(crc32c(&data)).to_le_bytes());
        self.file.write_all(&rec)?;
        self.file.flush()
    }

    /// Writes the scalars of one step.
    pub fn scalars(&mut self, step: i64, values: &[(&str, f32)]) -> std::io::Result<()> {
        let value = values
            .iter()
            .map(|(t, v)| SummaryValue {
                tag: t.to_string(),
                simple_value: *v,
            })
            .collect();
        self.write(&Event {
            wall_time: wall_time(),
            step,
            file_version: None,
            summary: Some(Summary { value }),
        })
    }
}

fn wall_time() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Reads back every event of a file, checking both CRCs of every record.
pub fn read_events(path: &Path) -> Result<Vec<Event>, String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let take = |a: usize, n: usize| bytes.get(a..a + n).ok_or(format!("truncated record at byte {a}"));
        let len_bytes = take(i, 8)?;
        let len = u64::from_le_bytes(len_bytes.try_into().map_err(|_| "length")?) as usize;
        let crc = u32::from_le_bytes(take(i + 8, 4)?.try_into().map_err(|_| "crc")?);
        if crc != masked(crc32c(len_bytes)) {
            return Err(format!("bad length CRC at byte {i}"));
        }
        let data = take(i + 12, len)?;
        let dcrc = u32::from_le_bytes(take(i + 12 + len, 4)?.try_into().map_err(|_| "crc")?);
        if dcrc != masked(crc32c(data)) {
            return Err(format!("bad data CRC at byte {i}"));
        }
        out.push(Event::decode(data).map_err(|e| e.to_string())?);
        i += 16 + len;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_known_value_and_round_trip() {
        // The standard check value of CRC-32C.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        let dir = std::env::temp_dir().join(format!("towline-tb-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut w = EventWriter::create(&dir).unwrap();
        w.scalars(7, &[("charts/success_rate", 0.25), ("losses/approx_kl", 0.01)])
            .unwrap();
        let events = read_events(&w.path).unwrap();
        assert_eq!(events.len(), 2);
        assert_eq!(events[0].file_version.as_deref(), Some("brain.Event:2"));
        let s = events[1].summary.as_ref().unwrap();
        assert_eq!(events[1].step, 7);
        assert_eq!(s.value[0].tag, "charts/success_rate");
        assert_eq!(s.value[0].simple_value, 0.25);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
