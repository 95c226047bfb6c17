//! TensorBoard event files: `tb/events.out.tfevents.<unix-time>.<host>` in the run folder, so
//! `tensorboard --logdir runs` and `wandb sync --sync-tensorboard` read a run.
//!
//! The file is a TFRecord stream: each record is its length (u64, little-endian), the masked
//! CRC32C of those 8 bytes, the data, and the masked CRC32C of the data. Each record's data is
//! one `tensorboard.Event` protobuf; the first one carries only `file_version = "brain.Event:2"`.
//! The messages below are the few fields of TensorBoard's `event.proto`, `summary.proto`,
//! `tensor.proto` and `tensor_shape.proto` that we write, with the same field numbers.
//!
//! Writing is best effort: a failure (a full disk) is logged once and ends this file's
//! writing, and training goes on. A record is written whole or the file is left alone after it
//! (a reader stops at a torn record, so nothing is appended after a failed write).

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use prost::Message;

/// The `file_version` of the first event, as TensorBoard's own writers put it.
pub(crate) const FILE_VERSION: &str = "brain.Event:2";

/// The CRC32C (Castagnoli) polynomial's CRC, as TFRecord uses it.
const CASTAGNOLI: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// TFRecord's mask over a CRC (a CRC of data that holds CRCs is weak, so the stored one is
/// rotated and offset).
const MASK_DELTA: u32 = 0xa282_ead8;

/// `tensorboard.Event`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct Event {
    /// Seconds since the Unix epoch.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// The x axis (environment steps here).
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// Only in the first event of a file.
    #[prost(string, optional, tag = "3")]
    pub file_version: Option<String>,
    /// Values logged at this step.
    #[prost(message, optional, tag = "5")]
    pub summary: Option<Summary>,
}

/// `tensorboard.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct Summary {
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorboard.Summary.Value`: a scalar (`simple_value`) or a tensor with plugin metadata.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct SummaryValue {
    #[prost(string, tag = "1")]
    pub tag: String,
    /// Set (even to 0) for a scalar: a oneof member, so present means present.
    #[prost(float, optional, tag = "2")]
    pub simple_value: Option<f32>,
    #[prost(message, optional, tag = "8")]
    pub tensor: Option<TensorProto>,
    #[prost(message, optional, tag = "9")]
    pub metadata: Option<SummaryMetadata>,
}

/// `tensorboard.SummaryMetadata`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct SummaryMetadata {
    #[prost(message, optional, tag = "1")]
    pub plugin_data: Option<PluginData>,
}

/// `tensorboard.SummaryMetadata.PluginData`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct PluginData {
    #[prost(string, tag = "1")]
    pub plugin_name: String,
    #[prost(bytes = "vec", tag = "2")]
    pub content: Vec<u8>,
}

/// `tensorboard.TensorProto`, the string case only.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct TensorProto {
    /// `tensorboard.DataType`.
    #[prost(int32, tag = "1")]
    pub dtype: i32,
    /// Empty: a scalar (rank 0).
    #[prost(message, optional, tag = "2")]
    pub tensor_shape: Option<TensorShapeProto>,
    #[prost(bytes = "vec", repeated, tag = "8")]
    pub string_val: Vec<Vec<u8>>,
}

/// `tensorboard.TensorShapeProto` (no dimensions written: a scalar).
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct TensorShapeProto {
    #[prost(message, repeated, tag = "2")]
    pub dim: Vec<TensorShapeDim>,
}

/// `tensorboard.TensorShapeProto.Dim`.
#[derive(Clone, PartialEq, prost::Message)]
pub(crate) struct TensorShapeDim {
    #[prost(int64, tag = "1")]
    pub size: i64,
}

/// `tensorboard.DataType.DT_STRING`.
pub(crate) const DT_STRING: i32 = 7;

/// CRC32C of `data`.
pub(crate) fn crc32c(data: &[u8]) -> u32 {
    CASTAGNOLI.checksum(data)
}

/// The masked CRC32C TFRecord stores.
pub(crate) fn masked_crc32c(data: &[u8]) -> u32 {
    let crc = crc32c(data);
    crc.rotate_right(15).wrapping_add(MASK_DELTA)
}

/// Appends one TFRecord holding `data` to `out`.
pub(crate) fn frame(data: &[u8], out: &mut Vec<u8>) {
    let len = (data.len() as u64).to_le_bytes();
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
}

/// Seconds since the Unix epoch now (0 on a clock before 1970).
fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// This machine's name for the file name: `/proc/sys/kernel/hostname`, else `$HOSTNAME`, else
/// `localhost`; anything but letters, digits, `-` and `_` becomes `_`, so it is one name part.
fn host_name() -> String {
    let raw = fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_default();
    let name: String = raw
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if name.is_empty() {
        "localhost".to_owned()
    } else {
        name
    }
}

/// A scalar summary value.
fn scalar(tag: &str, value: f64) -> SummaryValue {
    SummaryValue {
        tag: tag.to_owned(),
        simple_value: Some(value as f32),
        ..SummaryValue::default()
    }
}

/// A text summary value: a rank-0 string tensor for TensorBoard's text plugin.
fn text(tag: &str, markdown: &str) -> SummaryValue {
    SummaryValue {
        tag: tag.to_owned(),
        simple_value: None,
        tensor: Some(TensorProto {
            dtype: DT_STRING,
            tensor_shape: Some(TensorShapeProto::default()),
            string_val: vec![markdown.as_bytes().to_vec()],
        }),
        metadata: Some(SummaryMetadata {
            plugin_data: Some(PluginData {
                plugin_name: "text".to_owned(),
                content: Vec::new(),
            }),
        }),
    }
}

/// `text` as a Markdown code block (each line indented by four spaces), so TOML's `#` comments
/// and `[tables]` show as written.
pub(crate) fn code_block(text: &str) -> String {
    text.lines().map(|l| format!("    {l}\n")).collect()
}

/// The final test's numbers (`eval.json`, `eval_eas.json`, `eval_last.json`) under `final/`.
pub(super) fn final_scalars(r: &super::FinalReport) -> [(&'static str, f64); 6] {
    [
        ("final/best_failure_rate", r.best_no_eas.failure_rate),
        ("final/best_return", r.best_no_eas.mean_return),
        ("final/best_eas_failure_rate", r.best_with_eas.failure_rate),
        ("final/best_eas_return", r.best_with_eas.mean_return),
        ("final/last_failure_rate", r.last.failure_rate),
        ("final/last_return", r.last.mean_return),
    ]
}

/// One event file of a run, written as the run goes (best effort, see the module docs).
#[derive(Debug)]
pub(crate) struct EventFile {
    path: PathBuf,
    file: Option<fs::File>,
    /// Set by the first failed write; nothing more is written after it.
    broken: AtomicBool,
}

impl EventFile {
    /// Creates `dir/events.out.tfevents.<unix-time>.<host>` (with `.1`, `.2`, ... after it when
    /// that name is taken) and writes the `file_version` event. On failure the result writes
    /// nothing and the failure is logged once.
    pub(crate) fn create(dir: &Path) -> Self {
        let now = unix_now();
        let base = format!("events.out.tfevents.{}.{}", now as u64, host_name());
        let mut path = dir.join(&base);
        let opened = fs::create_dir_all(dir).and_then(|()| {
            let mut n = 0u32;
            loop {
                match fs::OpenOptions::new()
                    .write(true)
                    .create_new(true)
                    .open(&path)
                {
                    Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && n < 1000 => {
                        n += 1;
                        path = dir.join(format!("{base}.{n}"));
                    }
                    other => return other,
                }
            }
        });
        let this = match opened {
            Ok(f) => Self {
                path,
                file: Some(f),
                broken: AtomicBool::new(false),
            },
            Err(e) => {
                warn(&path, &e);
                Self {
                    path,
                    file: None,
                    broken: AtomicBool::new(true),
                }
            }
        };
        this.write_event(&Event {
            wall_time: now,
            step: 0,
            file_version: Some(FILE_VERSION.to_owned()),
            summary: None,
        });
        this
    }

    /// The file's path.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Scalars `(tag, value)` at `step` in one event.
    pub(crate) fn scalars<'a>(&self, step: u64, values: impl IntoIterator<Item = (&'a str, f64)>) {
        let value = values.into_iter().map(|(t, v)| scalar(t, v)).collect();
        self.summary(step, Summary { value });
    }

    /// A text summary (Markdown) at `step`.
    pub(crate) fn text(&self, step: u64, tag: &str, markdown: &str) {
        self.summary(
            step,
            Summary {
                value: vec![text(tag, markdown)],
            },
        );
    }

    fn summary(&self, step: u64, summary: Summary) {
        self.write_event(&Event {
            wall_time: unix_now(),
            step: i64::try_from(step).unwrap_or(i64::MAX),
            file_version: None,
            summary: Some(summary),
        });
    }

    /// Writes one record; the first failure is logged and stops all later writes.
    fn write_event(&self, event: &Event) {
        if self.broken.load(Ordering::Relaxed) {
            return;
        }
        let Some(mut file) = self.file.as_ref() else {
            return;
        };
        let mut record = Vec::with_capacity(event.encoded_len() + 16);
        frame(&event.encode_to_vec(), &mut record);
        if let Err(e) = file.write_all(&record).and_then(|()| file.flush()) {
            self.broken.store(true, Ordering::Relaxed);
            warn(&self.path, &e);
        }
    }
}

fn warn(path: &Path, e: &std::io::Error) {
    tracing::warn!(
        "TensorBoard events not written to {}: {e} (training goes on; metrics.csv has the same \
         numbers)",
        path.display()
    );
}

/// Splits a TFRecord stream into its records' data, checking both CRCs of each.
#[cfg(test)]
pub(super) fn records(mut bytes: &[u8]) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    while !bytes.is_empty() {
        assert!(bytes.len() >= 12, "torn header");
        let (len, rest) = bytes.split_at(8);
        let (len_crc, rest) = rest.split_at(4);
        assert_eq!(
            u32::from_le_bytes(len_crc.try_into().unwrap()),
            masked_crc32c(len)
        );
        let n = u64::from_le_bytes(len.try_into().unwrap()) as usize;
        assert!(rest.len() >= n + 4, "torn record");
        let (data, rest) = rest.split_at(n);
        let (data_crc, rest) = rest.split_at(4);
        assert_eq!(
            u32::from_le_bytes(data_crc.try_into().unwrap()),
            masked_crc32c(data)
        );
        out.push(data.to_vec());
        bytes = rest;
    }
    out
}

/// The events of the event file `path`.
#[cfg(test)]
pub(super) fn read_events(path: &Path) -> Vec<Event> {
    let bytes = fs::read(path).unwrap();
    records(&bytes)
        .iter()
        .map(|d| Event::decode(d.as_slice()).unwrap())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_check_values() {
        // The standard check value of CRC-32C, and RFC 3720's 32 zero bytes.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        // Masked by hand: 0xE3069283 rotated right by 15 is 0x2507C60D, plus 0xA282EAD8 is
        // 0xC78AB0E5.
        assert_eq!(masked_crc32c(b"123456789"), 0xC78A_B0E5);
    }

    #[test]
    fn frame_of_an_empty_record() {
        let mut out = Vec::new();
        frame(&[], &mut out);
        assert_eq!(out.len(), 16);
        assert_eq!(&out[..8], &[0u8; 8]);
        assert_eq!(records(&out), vec![Vec::<u8>::new()]);
    }

    #[test]
    fn scalar_event_bytes_by_hand() {
        // wall_time 1.0 (field 1, fixed64), step 3 (field 2, varint), one value tag "a"
        // simple_value 0.0 (written: a oneof member).
        let ev = Event {
            wall_time: 1.0,
            step: 3,
            file_version: None,
            summary: Some(Summary {
                value: vec![scalar("a", 0.0)],
            }),
        };
        let want: Vec<u8> = [
            &[0x09][..],
            &1.0f64.to_le_bytes(),
            &[0x10, 0x03],
            // summary (field 5, length 10): value (field 1, length 8): tag, simple_value.
            &[0x2a, 0x0a, 0x0a, 0x08, 0x0a, 0x01, b'a', 0x15, 0, 0, 0, 0],
        ]
        .concat();
        assert_eq!(ev.encode_to_vec(), want);
    }

    #[test]
    fn written_file_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let tb = dir.path().join("tb");
        let f = EventFile::create(&tb);
        f.text(0, "config", &code_block("[train]\nbatch = 64"));
        f.scalars(100, [("eval_failure_rate", 0.25), ("best", 1.0)]);
        f.scalars(200, [("eval_failure_rate", 0.0)]);
        let name = f.path().file_name().unwrap().to_string_lossy().into_owned();
        assert!(name.starts_with("events.out.tfevents."), "{name}");
        // A second file in the same second gets a name of its own.
        let g = EventFile::create(&tb);
        assert_ne!(g.path(), f.path());

        let events = read_events(f.path());
        assert_eq!(events.len(), 4);
        assert_eq!(events[0].file_version.as_deref(), Some(FILE_VERSION));
        assert!(events[0].summary.is_none());

        let t = &events[1].summary.as_ref().unwrap().value[0];
        assert_eq!(t.tag, "config");
        let tensor = t.tensor.as_ref().unwrap();
        assert_eq!(tensor.dtype, DT_STRING);
        assert_eq!(
            tensor.string_val,
            vec![b"    [train]\n    batch = 64\n".to_vec()]
        );
        let plugin = t.metadata.as_ref().unwrap().plugin_data.as_ref().unwrap();
        assert_eq!(plugin.plugin_name, "text");

        assert_eq!(events[2].step, 100);
        let v = &events[2].summary.as_ref().unwrap().value;
        assert_eq!(v.len(), 2);
        assert_eq!(
            (v[0].tag.as_str(), v[0].simple_value),
            ("eval_failure_rate", Some(0.25))
        );
        assert_eq!((v[1].tag.as_str(), v[1].simple_value), ("best", Some(1.0)));
        assert_eq!(events[3].step, 200);
        assert_eq!(
            events[3].summary.as_ref().unwrap().value[0].simple_value,
            Some(0.0)
        );
        assert!(events[3].wall_time >= events[0].wall_time);
    }

    #[test]
    fn an_unwritable_folder_is_not_an_error() {
        let dir = tempfile::tempdir().unwrap();
        // A file where the folder should be: creating it fails, writing does nothing.
        let blocked = dir.path().join("tb");
        fs::write(&blocked, b"x").unwrap();
        let f = EventFile::create(&blocked);
        f.scalars(1, [("a", 1.0)]);
        assert_eq!(fs::read(&blocked).unwrap(), b"x");
    }
}
