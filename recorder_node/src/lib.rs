//! The recorder's core: a rosbag2 bag directory as Jazzy writes it, with
//! MCAP storage. Messages arrive as CDR bytes (with their 4-byte
//! encapsulation header) and go, with their receive and publish times, into
//! MCAP files (profile `ros2`, one `ros2msg` schema per type with its
//! dependencies, `cdr` channels carrying their offered QoS); `metadata.yaml`
//! (rosbag2 version 9) lists the files and counts.
//!
//! Crash safety: the bag is written in segments (`bag_0.mcap`,
//! `bag_1.mcap`, ...), each closed after `segment_ns` of receive time and
//! then listed in a rewritten `metadata.yaml`. A recorder killed with
//! SIGKILL leaves every closed segment complete and listed; only the open
//! segment (at most `segment_ns` of data) is lost.
//!
//! Memory: the MCAP writer streams a chunk's messages to the file and keeps
//! only the chunk's message index (16 bytes per message) until the chunk
//! closes; chunks close at [`CHUNK_BYTES`], so that index stays near 150 KB
//! whatever the message rate. (With one chunk per segment, a lockstep run in
//! a container, about 270 000 messages a second, held a 4 MB index that
//! came and went with each segment: the process's resident memory swung by
//! 12% with the segment's phase.)

pub mod node;
pub mod tap;

/// An MCAP chunk closes once it holds this many bytes (the mcap crate's
/// default, `WriteOptions::DEFAULT_CHUNK_SIZE`).
pub const CHUNK_BYTES: u64 = mcap::WriteOptions::DEFAULT_CHUNK_SIZE;

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// One topic of the bag.
#[derive(Debug, Clone)]
pub struct TopicInfo {
    /// ROS name, e.g. `/follower_1/estimate`.
    pub name: String,
    /// ROS type, e.g. `ftc_msgs/msg/Estimate`.
    pub ros_type: String,
    /// The offered QoS as rosbag2 writes it (one profile).
    pub qos: QosProfileInfo,
}

/// The QoS fields rosbag2 records.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QosProfileInfo {
    pub reliable: bool,
    pub transient_local: bool,
    pub depth: u32,
}

impl QosProfileInfo {
    /// The profile as rosbag2 (Jazzy, metadata version 9) writes it in YAML.
    fn yaml_lines(&self, indent: &str) -> String {
        let forever = "sec: 2147483647\n{i}    nsec: 4294967295";
        let forever = forever.replace("{i}", indent);
        format!(
            "{i}- history: keep_last\n{i}  depth: {d}\n{i}  reliability: {r}\n{i}  durability: {du}\n{i}  deadline:\n{i}    {f}\n{i}  lifespan:\n{i}    {f}\n{i}  liveliness: automatic\n{i}  liveliness_lease_duration:\n{i}    {f}\n{i}  avoid_ros_namespace_conventions: false\n",
            i = indent,
            d = self.depth,
            r = if self.reliable { "reliable" } else { "best_effort" },
            du = if self.transient_local { "transient_local" } else { "volatile" },
            f = forever,
        )
    }

    /// The `offered_qos_profiles` string of an MCAP channel.
    pub fn channel_yaml(&self) -> String {
        self.yaml_lines("")
    }
}

/// The MCAP schema text of a type: its `.msg` and dependencies, if known.
pub fn schema_of(ros_type: &str) -> Option<String> {
    let short = ros_type.replace("/msg/", "/");
    ftc_msgs::mcap_schema(&short)
}

struct Segment {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, u16>,
    count: u64,
    start_ns: u64,
    end_ns: u64,
    opened_ns: u64,
}

struct FileInfo {
    path: String,
    start_ns: u64,
    end_ns: u64,
    count: u64,
}

struct TopicRecord {
    info: TopicInfo,
    /// Messages in closed segments, and in the open one.
    closed: u64,
    open: u64,
}

/// A bag being written.
pub struct BagWriter {
    dir: PathBuf,
    segment_ns: u64,
    segment: Option<Segment>,
    next_index: usize,
    closed: Vec<FileInfo>,
    topics: BTreeMap<String, TopicRecord>,
    sequence: u32,
}

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

impl BagWriter {
    /// Creates the bag directory, or continues the bag in it (a recorder
    /// restarted after a crash: the segments its metadata.yaml lists are
    /// kept, a segment it was writing when killed is left out).
    pub fn create(dir: &Path, segment_ns: u64) -> Result<BagWriter, String> {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        let mut bag = BagWriter {
            dir: dir.to_path_buf(),
            segment_ns: segment_ns.max(1),
            segment: None,
            next_index: 0,
            closed: Vec::new(),
            topics: BTreeMap::new(),
            sequence: 0,
        };
        if dir.join("metadata.yaml").exists() {
            bag.resume()?;
        }
        // Never reuse the name of a file on disk (e.g. a truncated segment).
        while dir.join(format!("bag_{}.mcap", bag.next_index)).exists() {
            bag.next_index += 1;
        }
        Ok(bag)
    }

    fn resume(&mut self) -> Result<(), String> {
        let path = self.dir.join("metadata.yaml");
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let v: serde_yaml::Value =
            serde_yaml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let info = &v["rosbag2_bagfile_information"];
        let bad = || format!("{} is not a bag this recorder wrote", path.display());
        for f in info["files"].as_sequence().ok_or_else(bad)? {
            self.closed.push(FileInfo {
                path: f["path"].as_str().ok_or_else(bad)?.to_string(),
                start_ns: f["starting_time"]["nanoseconds_since_epoch"]
                    .as_u64()
                    .unwrap_or(0),
                end_ns: f["starting_time"]["nanoseconds_since_epoch"]
                    .as_u64()
                    .unwrap_or(0)
                    + f["duration"]["nanoseconds"].as_u64().unwrap_or(0),
                count: f["message_count"].as_u64().unwrap_or(0),
            });
        }
        for t in info["topics_with_message_count"]
            .as_sequence()
            .ok_or_else(bad)?
        {
            let m = &t["topic_metadata"];
            let q = &m["offered_qos_profiles"][0];
            let qos = QosProfileInfo {
                reliable: q["reliability"].as_str() == Some("reliable"),
                transient_local: q["durability"].as_str() == Some("transient_local"),
                depth: q["depth"].as_u64().unwrap_or(64) as u32,
            };
            let info = TopicInfo {
                name: m["name"].as_str().ok_or_else(bad)?.to_string(),
                ros_type: m["type"].as_str().ok_or_else(bad)?.to_string(),
                qos,
            };
            let closed = t["message_count"].as_u64().unwrap_or(0);
            self.topics.insert(
                info.name.clone(),
                TopicRecord {
                    info,
                    closed,
                    open: 0,
                },
            );
        }
        Ok(())
    }

    /// Declares a topic (before its first message).
    pub fn add_topic(&mut self, info: TopicInfo) {
        self.topics.entry(info.name.clone()).or_insert(TopicRecord {
            info,
            closed: 0,
            open: 0,
        });
    }

    /// Messages written so far (closed and open segments).
    pub fn message_count(&self) -> u64 {
        self.topics.values().map(|t| t.closed + t.open).sum()
    }

    pub fn topic_count(&self, name: &str) -> u64 {
        self.topics.get(name).map_or(0, |t| t.closed + t.open)
    }

    /// A continued bag: the receive time of its last recorded message.
    /// Samples published before it are already in the bag (a restarted
    /// recorder gets them again from transient-local history).
    pub fn resumed_until(&self) -> Option<u64> {
        self.closed
            .iter()
            .filter(|f| f.count > 0)
            .map(|f| f.end_ns)
            .max()
    }

    pub fn has_topic(&self, name: &str) -> bool {
        self.topics.contains_key(name)
    }

    fn open_segment(&mut self, now_ns: u64) -> Result<(), String> {
        let name = format!("bag_{}.mcap", self.next_index);
        self.next_index += 1;
        let path = self.dir.join(&name);
        let f =
            File::create(&path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library("ftc-mas recorder_node")
            .compression(None)
            .chunk_size(Some(CHUNK_BYTES))
            .create(BufWriter::new(f))
            .map_err(err)?;
        self.segment = Some(Segment {
            path,
            writer,
            channels: HashMap::new(),
            count: 0,
            start_ns: u64::MAX,
            end_ns: 0,
            opened_ns: now_ns,
        });
        Ok(())
    }

    fn channel(&mut self, topic: &str) -> Result<u16, String> {
        let seg = self.segment.as_mut().expect("open segment");
        if let Some(&id) = seg.channels.get(topic) {
            return Ok(id);
        }
        let rec = self
            .topics
            .get(topic)
            .ok_or_else(|| format!("topic {topic} was not added"))?;
        let schema = schema_of(&rec.info.ros_type).unwrap_or_default();
        let short = rec.info.ros_type.clone();
        let schema_id = seg
            .writer
            .add_schema(&short, "ros2msg", schema.as_bytes())
            .map_err(err)?;
        let mut meta = BTreeMap::new();
        meta.insert(
            "offered_qos_profiles".to_string(),
            rec.info.qos.channel_yaml(),
        );
        meta.insert("topic_type_hash".to_string(), String::new());
        let id = seg
            .writer
            .add_channel(schema_id, topic, "cdr", &meta)
            .map_err(err)?;
        seg.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes one message: `cdr` holds the encapsulation header and body.
    pub fn write(
        &mut self,
        topic: &str,
        log_ns: u64,
        publish_ns: u64,
        cdr: &[u8],
    ) -> Result<(), String> {
        if self
            .segment
            .as_ref()
            .is_some_and(|s| log_ns.saturating_sub(s.opened_ns) >= self.segment_ns)
        {
            self.close_segment()?;
        }
        if self.segment.is_none() {
            self.open_segment(log_ns)?;
        }
        let channel_id = self.channel(topic)?;
        self.sequence = self.sequence.wrapping_add(1);
        let seg = self.segment.as_mut().expect("open");
        seg.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time: log_ns,
                    publish_time: publish_ns,
                },
                cdr,
            )
            .map_err(err)?;
        seg.count += 1;
        seg.start_ns = seg.start_ns.min(log_ns);
        seg.end_ns = seg.end_ns.max(log_ns);
        if let Some(t) = self.topics.get_mut(topic) {
            t.open += 1;
        }
        Ok(())
    }

    /// Closes the open segment if it is due (call periodically).
    pub fn tick(&mut self, now_ns: u64) -> Result<(), String> {
        if self
            .segment
            .as_ref()
            .is_some_and(|s| now_ns.saturating_sub(s.opened_ns) >= self.segment_ns)
        {
            self.close_segment()?;
        }
        Ok(())
    }

    fn close_segment(&mut self) -> Result<(), String> {
        if let Some(mut seg) = self.segment.take() {
            seg.writer.finish().map_err(err)?;
            let mut w = seg.writer.into_inner();
            w.flush().map_err(err)?;
            w.get_ref().sync_data().map_err(err)?;
            let name = seg
                .path
                .file_name()
                .expect("file")
                .to_string_lossy()
                .to_string();
            self.closed.push(FileInfo {
                path: name,
                start_ns: if seg.count == 0 {
                    seg.opened_ns
                } else {
                    seg.start_ns
                },
                end_ns: if seg.count == 0 {
                    seg.opened_ns
                } else {
                    seg.end_ns
                },
                count: seg.count,
            });
            for t in self.topics.values_mut() {
                t.closed += t.open;
                t.open = 0;
            }
            self.write_metadata()?;
        }
        Ok(())
    }

    /// Closes the bag: the open segment and a final metadata.yaml.
    pub fn finish(&mut self) -> Result<(), String> {
        self.close_segment()?;
        self.write_metadata()
    }

    /// Writes metadata.yaml (atomically: a temporary file, then a rename).
    fn write_metadata(&self) -> Result<(), String> {
        // The earliest start and latest end of the segments with messages.
        let (start, end) = self
            .closed
            .iter()
            .filter(|f| f.count > 0)
            .map(|f| (f.start_ns, f.end_ns))
            .reduce(|(s0, e0), (s1, e1)| (s0.min(s1), e0.max(e1)))
            .unwrap_or((0, 0));
        let total: u64 = self.closed.iter().map(|f| f.count).sum();
        // Per-topic counts of the closed segments only (what the files hold).
        let mut s = String::new();
        s += "rosbag2_bagfile_information:\n";
        s += "  version: 9\n";
        s += "  storage_identifier: mcap\n";
        s += "  duration:\n";
        s += &format!("    nanoseconds: {}\n", end.saturating_sub(start));
        s += "  starting_time:\n";
        s += &format!("    nanoseconds_since_epoch: {start}\n");
        s += &format!("  message_count: {total}\n");
        s += "  topics_with_message_count:\n";
        for t in self.topics.values() {
            s += "    - topic_metadata:\n";
            s += &format!("        name: {}\n", t.info.name);
            s += &format!("        type: {}\n", t.info.ros_type);
            s += "        serialization_format: cdr\n";
            s += "        offered_qos_profiles:\n";
            s += &t.info.qos.yaml_lines("          ");
            s += "        type_description_hash: \"\"\n";
            s += &format!("      message_count: {}\n", t.closed);
        }
        s += "  compression_format: \"\"\n";
        s += "  compression_mode: \"\"\n";
        s += "  relative_file_paths:\n";
        for f in &self.closed {
            s += &format!("    - {}\n", f.path);
        }
        s += "  files:\n";
        for f in &self.closed {
            s += &format!("    - path: {}\n", f.path);
            s += "      starting_time:\n";
            s += &format!("        nanoseconds_since_epoch: {}\n", f.start_ns);
            s += "      duration:\n";
            s += &format!(
                "        nanoseconds: {}\n",
                f.end_ns.saturating_sub(f.start_ns)
            );
            s += &format!("      message_count: {}\n", f.count);
        }
        s += "  custom_data: ~\n";
        s += "  ros_distro: jazzy\n";
        let tmp = self.dir.join("metadata.yaml.tmp");
        std::fs::write(&tmp, s).map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
        std::fs::rename(&tmp, self.dir.join("metadata.yaml")).map_err(err)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A segment holding several MB closes its MCAP chunks at
    /// [`CHUNK_BYTES`] (so the writer's in-memory message index stays
    /// small), and every message reads back, in order, from the one file.
    #[test]
    fn a_large_segment_is_written_in_chunks_of_chunk_bytes() {
        let dir = std::env::temp_dir().join(format!("ftc-recorder-chunks-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // One segment for the whole test (an hour of receive time).
        let mut bag = BagWriter::create(&dir, 3_600_000_000_000).unwrap();
        bag.add_topic(TopicInfo {
            name: "/t".into(),
            ros_type: "std_msgs/msg/String".into(),
            qos: QosProfileInfo {
                reliable: true,
                transient_local: false,
                depth: 64,
            },
        });
        const N: u64 = 40_000;
        for k in 0..N {
            // CDR header, then a u32 length and the string (100 bytes).
            let mut cdr = vec![0, 1, 0, 0];
            cdr.extend_from_slice(&101u32.to_le_bytes());
            cdr.extend_from_slice(format!("{k:0100}").as_bytes());
            cdr.push(0);
            bag.write("/t", 1_000 + k, k, &cdr).unwrap();
        }
        bag.finish().unwrap();
        let files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
            .collect();
        assert_eq!(files.len(), 1, "one segment");
        let bytes = std::fs::read(files[0].path()).unwrap();
        let summary = mcap::read::Summary::read(&bytes)
            .unwrap()
            .expect("a summary");
        let written = N * 113;
        assert!(
            summary.chunk_indexes.len() as u64 >= written / CHUNK_BYTES,
            "{} chunks for {written} bytes of messages",
            summary.chunk_indexes.len()
        );
        for c in &summary.chunk_indexes {
            assert!(
                c.uncompressed_size <= CHUNK_BYTES + 1024,
                "a chunk of {} bytes",
                c.uncompressed_size
            );
        }
        let seqs: Vec<u64> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap().publish_time)
            .collect();
        assert_eq!(seqs, (0..N).collect::<Vec<_>>());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
