//! MCAP recording of every topic, and reading recordings back.
//!
//! Images are Foxglove `RawImage` (protobuf), so Foxglove and rerun show them: `/rack/frame`
//! (rgb8), `/rack/instance_ids` (the simulator's instance ids, `16UC1`; the sim-truth
//! segmenter's input), `/rack/depth` (an RGB-D camera's depth image, `16UC1` in millimetres, 0:
//! no reading — the ROS depth convention), `/complement/image` (rgb8). Events are JSON with a JSON Schema, one
//! channel per stage (`/events/<stage>`). Chunked (zstd) with small chunks, so a file cut off
//! by a crash still reads up to its last complete chunk; finalised (summary, index) on close.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use foxglove::messages::{RawImage, Timestamp};
use foxglove::{Decode, Encode};
use image::RgbImage;
use stackpick_schemas::events::Event;

use super::viewer::Viewer;

/// Image topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    Frame,
    Complement,
}

impl Topic {
    pub fn name(&self) -> &'static str {
        match self {
            Topic::Frame => "/rack/frame",
            Topic::Complement => "/complement/image",
        }
    }
}

pub const IDS_TOPIC: &str = "/rack/instance_ids";
pub const DEPTH_TOPIC: &str = "/rack/depth";
pub const EVENT_PREFIX: &str = "/events/";

/// Writes an MCAP file as records arrive; the file appears under its name only when closed
/// cleanly (`<name>.partial` until then, which still reads up to its last chunk).
pub struct Recorder {
    writer: mcap::Writer<BufWriter<File>>,
    partial: PathBuf,
    dest: PathBuf,
    image_schema: u16,
    event_schema: u16,
    channels: BTreeMap<String, u16>,
    count: u64,
    /// A rerun stream fed with the same records; a failure there is reported once and the
    /// stream dropped — the recording goes on.
    viewer: Option<Viewer>,
}

fn ts(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

impl Recorder {
    pub fn create(dest: &Path) -> Result<Self> {
        if let Some(dir) = dest.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let partial = dest.with_extension("mcap.partial");
        let file = File::create(&partial)
            .with_context(|| format!("creating the recording {}", partial.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(256 * 1024))
            .profile("")
            .create(BufWriter::new(file))
            .context("starting the MCAP writer")?;
        let s = RawImage::get_schema().context("RawImage has a schema")?;
        let image_schema = writer.add_schema(&s.name, &s.encoding, &s.data)?;
        let schema = schemars::schema_for!(Event);
        let event_schema = writer.add_schema(
            "stackpick.Event",
            "jsonschema",
            serde_json::to_string(&schema)?.as_bytes(),
        )?;
        Ok(Self {
            writer,
            partial,
            dest: dest.to_path_buf(),
            image_schema,
            event_schema,
            channels: BTreeMap::new(),
            count: 0,
            viewer: None,
        })
    }

    /// A recorder that also streams to rerun when `rerun` names a target (see [`Viewer::open`]).
    /// The stream is opened first, so a bad target leaves no recording behind.
    pub fn for_run(dest: &Path, rerun: Option<&str>) -> Result<Self> {
        let viewer = match rerun {
            Some(t) => {
                let name = dest
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "run".into());
                Some(Viewer::open(t, &name)?)
            }
            None => None,
        };
        let mut r = Self::create(dest)?;
        r.viewer = viewer;
        Ok(r)
    }

    fn tee(&mut self, f: impl FnOnce(&mut Viewer) -> Result<()>) {
        if let Some(v) = self.viewer.as_mut()
            && let Err(e) = f(v)
        {
            tracing::warn!("rerun stream stopped (the recording goes on): {e:#}");
            self.viewer = None;
        }
    }

    fn channel(&mut self, topic: &str, image: bool) -> Result<u16> {
        if let Some(c) = self.channels.get(topic) {
            return Ok(*c);
        }
        let c = if image {
            self.writer
                .add_channel(self.image_schema, topic, "protobuf", &BTreeMap::new())?
        } else {
            self.writer
                .add_channel(self.event_schema, topic, "json", &BTreeMap::new())?
        };
        self.channels.insert(topic.to_owned(), c);
        Ok(c)
    }

    fn write(&mut self, topic: &str, image: bool, seq: u32, ns: u64, data: &[u8]) -> Result<()> {
        let channel_id = self.channel(topic, image)?;
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: seq,
                log_time: ns,
                publish_time: ns,
            },
            data,
        )?;
        self.count += 1;
        Ok(())
    }

    pub fn event(&mut self, e: &Event) -> Result<()> {
        let topic = format!("{EVENT_PREFIX}{}", e.meta.stage);
        let data = serde_json::to_vec(e)?;
        self.write(&topic, false, e.meta.seq as u32, e.meta.stamp_ns, &data)?;
        // Each event as it is recorded, for whoever watches a run (`RUST_LOG=stackpick::event=debug`).
        tracing::debug!(target: "stackpick::event", "{}", String::from_utf8_lossy(&data));
        self.tee(|v| v.event(e));
        Ok(())
    }

    pub fn image(&mut self, topic: Topic, seq: u32, ns: u64, img: &RgbImage) -> Result<()> {
        let msg = RawImage {
            timestamp: Some(ts(ns)),
            frame_id: "camera".into(),
            width: img.width(),
            height: img.height(),
            encoding: "rgb8".into(),
            step: img.width() * 3,
            data: img.as_raw().clone().into(),
        };
        let mut buf = Vec::with_capacity(img.as_raw().len() + 64);
        msg.encode(&mut buf)?;
        self.write(topic.name(), true, seq, ns, &buf)?;
        self.tee(|v| v.image(topic, seq as u64, ns, img));
        Ok(())
    }

    pub fn ids(&mut self, seq: u32, ns: u64, width: u32, height: u32, ids: &[u16]) -> Result<()> {
        self.plane(IDS_TOPIC, seq, ns, width, height, ids)
    }

    /// A frame's depth image (millimetres, 0: no reading).
    pub fn depth(&mut self, seq: u32, ns: u64, width: u32, height: u32, mm: &[u16]) -> Result<()> {
        self.plane(DEPTH_TOPIC, seq, ns, width, height, mm)?;
        self.tee(|v| v.depth(u64::from(seq), ns, width, height, mm));
        Ok(())
    }

    /// A `16UC1` image on `topic`.
    fn plane(
        &mut self,
        topic: &str,
        seq: u32,
        ns: u64,
        width: u32,
        height: u32,
        ids: &[u16],
    ) -> Result<()> {
        let data: Vec<u8> = ids.iter().flat_map(|v| v.to_le_bytes()).collect();
        let msg = RawImage {
            timestamp: Some(ts(ns)),
            frame_id: "camera".into(),
            width,
            height,
            encoding: "16UC1".into(),
            step: width * 2,
            data: data.into(),
        };
        let mut buf = Vec::new();
        msg.encode(&mut buf)?;
        self.write(topic, true, seq, ns, &buf)
    }

    /// Where the finished recording goes.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    pub fn finish(mut self) -> Result<u64> {
        if let Some(v) = self.viewer.take()
            && let Err(e) = v.finish()
        {
            tracing::warn!("{e:#}");
        }
        self.writer.finish().context("finishing the MCAP file")?;
        drop(self.writer);
        std::fs::rename(&self.partial, &self.dest)
            .with_context(|| format!("moving the finished recording to {}", self.dest.display()))?;
        Ok(self.count)
    }
}

/// A recording read back.
#[derive(Debug, Default)]
pub struct Recording {
    pub events: Vec<Event>,
    /// Frames by frame number.
    pub frames: BTreeMap<u64, Arc<RgbImage>>,
    pub ids: BTreeMap<u64, Arc<Vec<u16>>>,
    /// Depth images (mm) by frame number, of an RGB-D camera's frames.
    pub depth: BTreeMap<u64, Arc<Vec<u16>>>,
    pub complements: BTreeMap<u64, Arc<RgbImage>>,
    /// Messages read; whether the file ended before its summary (cut off).
    pub messages: u64,
    pub truncated: bool,
}

fn decode_image(path: &Path, topic: &str, seq: u32, data: &[u8]) -> Result<RawImage> {
    RawImage::decode(data).map_err(|e| {
        anyhow::anyhow!(
            "{}: {topic} message {seq}: not a foxglove.RawImage: {e}",
            path.display()
        )
    })
}

/// Reads a recording. A file cut off by a crash yields everything up to its last complete
/// chunk (`truncated`); a corrupt one is an error naming the file and the record.
pub fn read(path: &Path) -> Result<Recording> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut rec = Recording::default();
    let stream = mcap::MessageStream::new(&bytes)
        .map_err(|e| anyhow::anyhow!("{}: not an MCAP file: {e}", path.display()))?;
    for (k, m) in stream.enumerate() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                // What a crash leaves: the tail of the file is missing.
                if rec.messages > 0
                    && matches!(
                        e,
                        mcap::McapError::UnexpectedEof | mcap::McapError::UnexpectedEoc
                    )
                {
                    rec.truncated = true;
                    break;
                }
                if k == 0 && matches!(e, mcap::McapError::BadMagic) {
                    bail!("{}: not an MCAP file ({e})", path.display());
                }
                bail!(
                    "{}: the record after message {k} is unreadable ({e}); the file is corrupt",
                    path.display()
                );
            }
        };
        rec.messages += 1;
        let topic = m.channel.topic.as_str();
        if let Some(_stage) = topic.strip_prefix(EVENT_PREFIX) {
            let e: Event = serde_json::from_slice(&m.data).map_err(|e| {
                anyhow::anyhow!(
                    "{}: {topic} message {}: field {}: {e}",
                    path.display(),
                    m.sequence,
                    e.line()
                )
            })?;
            rec.events.push(e);
        } else if topic == Topic::Frame.name() || topic == Topic::Complement.name() {
            let raw = decode_image(path, topic, m.sequence, &m.data)?;
            if raw.encoding != "rgb8" || raw.data.len() != (raw.width * raw.height * 3) as usize {
                bail!(
                    "{}: {topic} message {}: field data: {} bytes for a {}×{} {} image",
                    path.display(),
                    m.sequence,
                    raw.data.len(),
                    raw.width,
                    raw.height,
                    raw.encoding
                );
            }
            let img = RgbImage::from_raw(raw.width, raw.height, raw.data.to_vec())
                .context("image size")?;
            let map = if topic == Topic::Frame.name() {
                &mut rec.frames
            } else {
                &mut rec.complements
            };
            map.insert(m.sequence as u64, Arc::new(img));
        } else if topic == IDS_TOPIC || topic == DEPTH_TOPIC {
            let raw = decode_image(path, topic, m.sequence, &m.data)?;
            if raw.encoding != "16UC1" || raw.data.len() != (raw.width * raw.height * 2) as usize {
                bail!(
                    "{}: {topic} message {}: field data: {} bytes for a {}×{} {} image (16UC1 \
                     expected)",
                    path.display(),
                    m.sequence,
                    raw.data.len(),
                    raw.width,
                    raw.height,
                    raw.encoding
                );
            }
            let ids: Vec<u16> = raw
                .data
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect();
            let map = if topic == IDS_TOPIC {
                &mut rec.ids
            } else {
                &mut rec.depth
            };
            map.insert(m.sequence as u64, Arc::new(ids));
        }
    }
    // A depth image is its frame's: the twin's check reads the two pixel for pixel.
    for (seq, d) in &rec.depth {
        if let Some(img) = rec.frames.get(seq)
            && d.len() != img.width() as usize * img.height() as usize
        {
            bail!(
                "{}: {DEPTH_TOPIC} message {seq}: field data: {} readings for frame {seq} of {}×{}",
                path.display(),
                d.len(),
                img.width(),
                img.height()
            );
        }
    }
    rec.events.sort_by_key(|e| e.meta.seq);
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame's depth image reads back with it; one of another size than its frame is
    /// refused, naming the file, the topic, the message and both sizes.
    #[test]
    fn a_depth_image_must_be_its_frames_size() {
        let tmp = tempfile::tempdir().unwrap();
        for (name, (w, h), ok) in [("same.mcap", (4, 2), true), ("other.mcap", (2, 2), false)] {
            let path = tmp.path().join(name);
            let mut r = Recorder::create(&path).unwrap();
            r.image(Topic::Frame, 3, 1, &RgbImage::new(4, 2)).unwrap();
            let mm: Vec<u16> = (1..=(w * h) as u16).collect();
            r.depth(3, 1, w, h, &mm).unwrap();
            r.finish().unwrap();
            match read(&path) {
                Ok(rec) => {
                    assert!(ok);
                    assert_eq!(rec.depth[&3].as_slice(), mm.as_slice());
                }
                Err(e) => {
                    assert!(!ok);
                    let e = format!("{e:#}");
                    assert!(
                        e.contains(name)
                            && e.contains(DEPTH_TOPIC)
                            && e.contains("message 3")
                            && e.contains("4 readings")
                            && e.contains("4×2"),
                        "{e}"
                    );
                }
            }
        }
    }
}
