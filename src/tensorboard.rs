//! TensorBoard event files, written without TensorFlow: the `Event` and `Summary` messages of
//! TensorBoard's `event.proto` / `summary.proto` (only the fields a scalar needs, with their
//! field numbers) encoded by prost, framed as TFRecords: the payload's length as a
//! little-endian u64, the masked CRC-32C of those 8 bytes, the payload, the masked CRC-32C of
//! the payload. A file starts with an event that carries only `file_version = "brain.Event:2"`.
//! TensorBoard, `tbparse` and TensorFlow's `summary_iterator` read these files.

use std::io::Write;
use std::path::{Path, PathBuf};

/// `tensorflow.Event`, the fields a scalar log uses.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Event {
    /// Seconds since the Unix epoch.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// The global step.
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// Set on the first event of a file only.
    #[prost(string, optional, tag = "3")]
    pub file_version: Option<String>,
    /// The values logged at this step.
    #[prost(message, optional, tag = "5")]
    pub summary: Option<Summary>,
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Summary {
    /// One value per tag.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value` with a `simple_value` (a scalar).
#[derive(Clone, PartialEq, prost::Message)]
pub struct SummaryValue {
    /// The series' name, `/`-separated groups as TensorBoard shows them.
    #[prost(string, tag = "1")]
    pub tag: String,
    /// The scalar.
    #[prost(float, optional, tag = "2")]
    pub simple_value: Option<f32>,
}

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), bitwise over a 256-entry table.
pub fn crc32c(data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let table = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (i, e) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0x82F6_3B78 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
            *e = c;
        }
        t
    });
    let mut crc = !0u32;
    for &b in data {
        crc = table[((crc ^ u32::from(b)) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// TFRecord's masked CRC: rotate right by 15 and add a constant.
pub fn masked_crc(data: &[u8]) -> u32 {
    crc32c(data).rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord around `payload`.
pub fn record(payload: &[u8]) -> Vec<u8> {
    let len = (payload.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(payload.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&masked_crc(payload).to_le_bytes());
    out
}

/// The records of a TFRecord file, their CRCs checked; an error names the first bad record.
pub fn read_records(bytes: &[u8]) -> Result<Vec<Vec<u8>>, String> {
    let mut out = Vec::new();
    let mut at = 0usize;
    while at < bytes.len() {
        let header = bytes
            .get(at..at + 12)
            .ok_or_else(|| format!("record {}: truncated header", out.len()))?;
        let len_bytes: [u8; 8] = header[..8].try_into().expect("8 bytes");
        let crc = u32::from_le_bytes(header[8..12].try_into().expect("4 bytes"));
        if crc != masked_crc(&len_bytes) {
            return Err(format!("record {}: bad length CRC", out.len()));
        }
        let len = usize::try_from(u64::from_le_bytes(len_bytes))
            .map_err(|_| format!("record {}: length too large", out.len()))?;
        let body = bytes
            .get(at + 12..at + 12 + len + 4)
            .ok_or_else(|| format!("record {}: truncated payload", out.len()))?;
        let (payload, crc) = body.split_at(len);
        if u32::from_le_bytes(crc.try_into().expect("4 bytes")) != masked_crc(payload) {
            return Err(format!("record {}: bad payload CRC", out.len()));
        }
        out.push(payload.to_vec());
        at += 12 + len + 4;
    }
    Ok(out)
}

fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// A scalar event log in a directory: `events.out.tfevents.<seconds>.<host>.<pid>.hec`,
/// TensorBoard's naming (it reads every file whose name contains `tfevents`).
pub struct EventWriter {
    file: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
}

impl EventWriter {
    /// Creates `dir` if needed and a new event file in it; the error names the directory.
    pub fn create(dir: &Path) -> anyhow::Result<Self> {
        use anyhow::Context as _;
        Self::create_in(dir)
            .with_context(|| format!("creating TensorBoard events in {}", dir.display()))
    }

    /// [`create`](Self::create), after removing the event files an earlier hec run wrote in
    /// `dir` (names containing `tfevents` and ending `.hec`; nothing else is touched), so that
    /// a run started again into the same output directory replaces the earlier one in
    /// TensorBoard as it replaces its `metrics.csv`. Returns the writer and how many files
    /// were removed.
    pub fn replace(dir: &Path) -> anyhow::Result<(Self, usize)> {
        use anyhow::Context as _;
        let mut removed = 0;
        if let Ok(entries) = std::fs::read_dir(dir) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.contains("tfevents") && name.ends_with(".hec") && e.path().is_file() {
                    std::fs::remove_file(e.path())
                        .with_context(|| format!("removing {}", e.path().display()))?;
                    removed += 1;
                }
            }
        }
        Ok((Self::create(dir)?, removed))
    }

    fn create_in(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let host = std::fs::read_to_string("/etc/hostname")
            .ok()
            .map(|h| h.trim().to_string())
            .filter(|h| !h.is_empty() && h.chars().all(|c| c.is_ascii_alphanumeric() || c == '-'))
            .unwrap_or_else(|| "localhost".into());
        let path = dir.join(format!(
            "events.out.tfevents.{}.{host}.{}.hec",
            now() as u64,
            std::process::id()
        ));
        let mut w = Self {
            file: std::io::BufWriter::new(std::fs::File::create(&path)?),
            path,
        };
        w.write_event(&Event {
            wall_time: now(),
            step: 0,
            file_version: Some("brain.Event:2".into()),
            summary: None,
        })?;
        Ok(w)
    }

    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write_event(&mut self, e: &Event) -> std::io::Result<()> {
        self.file
            .write_all(&record(&prost::Message::encode_to_vec(e)))
    }

    /// Logs `values` (tag, value) at `step`, one event. Non-finite values are written as they
    /// are (TensorBoard shows them as gaps).
    pub fn scalars<S: AsRef<str>>(
        &mut self,
        step: u64,
        values: &[(S, f64)],
    ) -> std::io::Result<()> {
        if values.is_empty() {
            return Ok(());
        }
        self.write_event(&Event {
            wall_time: now(),
            step: i64::try_from(step).unwrap_or(i64::MAX),
            file_version: None,
            summary: Some(Summary {
                value: values
                    .iter()
                    .map(|(tag, v)| SummaryValue {
                        tag: tag.as_ref().to_string(),
                        simple_value: Some(*v as f32),
                    })
                    .collect(),
            }),
        })
    }

    /// Writes what is buffered to the file (TensorBoard reads a growing file as it grows).
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl Drop for EventWriter {
    fn drop(&mut self) {
        let _ = self.file.flush();
    }
}

/// The scalars of one finished episode, logged at the run's environment step count:
/// `episode/return`, `episode/length`, `episode/success`, `params/version`, and with options
/// `options/switch_rate` (terminations per step) and `options/share_<o>` (the share of the
/// episode's steps in option o).
pub fn episode_scalars(r: &hec_actor::EpisodeReport) -> Vec<(String, f64)> {
    let steps = r.steps.max(1) as f64;
    let mut v = vec![
        ("episode/return".to_string(), f64::from(r.ret)),
        ("episode/length".to_string(), r.steps as f64),
        ("episode/success".to_string(), f64::from(u8::from(r.solved))),
        ("params/version".to_string(), r.version as f64),
    ];
    if r.option_steps.len() > 1 {
        v.push(("options/switch_rate".to_string(), r.switches as f64 / steps));
        for (o, &s) in r.option_steps.iter().enumerate() {
            v.push((format!("options/share_{o}"), s as f64 / steps));
        }
    }
    v
}

/// The learner's live figures: its steps, newest version and update rate, each timescale's
/// loss (those that have updated), and, given the version an actor acted with, that actor's
/// lag behind the learner (`actors/lag`, in learner steps).
pub fn learner_scalars(p: &hec_learner::Progress, acted_with: Option<u64>) -> Vec<(String, f64)> {
    let mut v = vec![
        ("learner/steps".to_string(), p.steps as f64),
        ("learner/version".to_string(), p.version as f64),
        ("learner/replans".to_string(), p.replans as f64),
        ("learner/updates_per_s".to_string(), p.updates_per_s),
    ];
    for (tag, loss) in [
        ("loss/value", p.value_loss),
        ("loss/policy", p.policy_loss),
        ("loss/termination", p.termination_loss),
    ] {
        if let Some(x) = loss {
            v.push((tag.to_string(), f64::from(x)));
        }
    }
    if let Some(acted) = acted_with {
        v.push((
            "actors/lag".to_string(),
            p.version.saturating_sub(acted) as f64,
        ));
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn crc32c_matches_the_published_check_values() {
        // RFC 3720 B.4 and the usual check string.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        assert_eq!(crc32c(&[0xffu8; 32]), 0x62A8_AB43);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn records_round_trip_and_a_flipped_bit_is_caught() {
        let mut bytes = record(b"hello");
        bytes.extend(record(b""));
        bytes.extend(record(&[7u8; 300]));
        let back = read_records(&bytes).unwrap();
        assert_eq!(back, vec![b"hello".to_vec(), vec![], vec![7u8; 300]]);
        let mut bad = bytes.clone();
        bad[14] ^= 1;
        assert!(read_records(&bad).unwrap_err().contains("record 0"));
        assert!(read_records(&bytes[..bytes.len() - 1])
            .unwrap_err()
            .contains("truncated"));
    }

    #[test]
    fn an_event_file_holds_the_version_then_each_scalar_at_its_step() {
        let dir = std::env::temp_dir().join(format!("hec-tb-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let path = {
            let mut w = EventWriter::create(&dir).unwrap();
            w.scalars(10, &[("a/x", 1.5), ("a/y", -2.0)]).unwrap();
            w.scalars(25, &[("a/x", 3.0)]).unwrap();
            w.path().to_path_buf()
        };
        assert!(path
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .contains("tfevents"));
        let records = read_records(&std::fs::read(&path).unwrap()).unwrap();
        let events: Vec<Event> = records
            .iter()
            .map(|r| Event::decode(r.as_slice()).unwrap())
            .collect();
        assert_eq!(events.len(), 3);
        assert_eq!(events[0].file_version.as_deref(), Some("brain.Event:2"));
        let got: Vec<(i64, String, f32)> = events[1..]
            .iter()
            .flat_map(|e| {
                let step = e.step;
                e.summary
                    .as_ref()
                    .unwrap()
                    .value
                    .iter()
                    .map(move |v| (step, v.tag.clone(), v.simple_value.unwrap()))
            })
            .collect();
        assert_eq!(
            got,
            vec![
                (10, "a/x".to_string(), 1.5),
                (10, "a/y".to_string(), -2.0),
                (25, "a/x".to_string(), 3.0)
            ]
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
