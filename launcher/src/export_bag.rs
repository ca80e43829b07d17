//! `ftc export BAG --csv DIR`: every topic of a rosbag2 bag (MCAP storage)
//! as a CSV file for pandas: one row per message, columns `log_time_ns`,
//! `publish_time_ns`, then the message's fields flattened (`header.stamp.sec`,
//! `x_hat_0`, `x_hat_1`, ...; nested message arrays as JSON text). Types the
//! suite knows (its own and the standard ones it uses) are decoded; other
//! topics are listed and skipped.

use std::collections::BTreeMap;
use std::path::Path;

use ros2_client::dds::rustdds::cdr_encoding::from_bytes;
use serde_json::Value;

type Le = byteorder::LittleEndian;
type Be = byteorder::BigEndian;

fn decode<T: serde::de::DeserializeOwned + serde::Serialize>(data: &[u8]) -> Result<Value, String> {
    if data.len() < 4 {
        return Err("message shorter than its encapsulation header".into());
    }
    let body = &data[4..];
    let v: T = match data[1] {
        0x01 => from_bytes::<T, Le>(body).map_err(|e| e.to_string())?.0,
        0x00 => from_bytes::<T, Be>(body).map_err(|e| e.to_string())?.0,
        other => return Err(format!("encapsulation {other:#x} is not plain CDR")),
    };
    serde_json::to_value(v).map_err(|e| e.to_string())
}

/// Decodes a message of a known type to JSON; None for unknown types.
pub fn decode_known(ros_type: &str, data: &[u8]) -> Option<Result<Value, String>> {
    use ::ftc_msgs::{diagnostic_msgs, ftc_msgs, rcl_interfaces, rosgraph_msgs, std_msgs};
    Some(match ros_type {
        "ftc_msgs/msg/AgentOutput" => decode::<ftc_msgs::AgentOutput>(data),
        "ftc_msgs/msg/AgentState" => decode::<ftc_msgs::AgentState>(data),
        "ftc_msgs/msg/Estimate" => decode::<ftc_msgs::Estimate>(data),
        "ftc_msgs/msg/TriggerPacket" => decode::<ftc_msgs::TriggerPacket>(data),
        "ftc_msgs/msg/TriggerStatus" => decode::<ftc_msgs::TriggerStatus>(data),
        "ftc_msgs/msg/ControlSequence" => decode::<ftc_msgs::ControlSequence>(data),
        "ftc_msgs/msg/PacketDelivery" => decode::<ftc_msgs::PacketDelivery>(data),
        "ftc_msgs/msg/ControlDelivery" => decode::<ftc_msgs::ControlDelivery>(data),
        "ftc_msgs/msg/LinkStatsArray" => decode::<ftc_msgs::LinkStatsArray>(data),
        "ftc_msgs/msg/StepDone" => decode::<ftc_msgs::StepDone>(data),
        "ftc_msgs/msg/FaultCommand" => decode::<ftc_msgs::FaultCommand>(data),
        "rosgraph_msgs/msg/Clock" => decode::<rosgraph_msgs::Clock>(data),
        "diagnostic_msgs/msg/DiagnosticArray" => decode::<diagnostic_msgs::DiagnosticArray>(data),
        "std_msgs/msg/String" => decode::<std_msgs::String>(data),
        "std_msgs/msg/Header" => decode::<std_msgs::Header>(data),
        "rcl_interfaces/msg/Log" => decode::<rcl_interfaces::Log>(data),
        _ => return None,
    })
}

/// Flattens a JSON message into (column, cell) pairs.
fn flatten(prefix: &str, v: &Value, out: &mut Vec<(String, String)>) {
    let name = |k: &str| {
        if prefix.is_empty() {
            k.to_string()
        } else {
            format!("{prefix}.{k}")
        }
    };
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                flatten(&name(k), x, out);
            }
        }
        Value::Array(a) if a.iter().all(|x| !x.is_object() && !x.is_array()) => {
            for (i, x) in a.iter().enumerate() {
                flatten(&format!("{prefix}_{i}"), x, out);
            }
        }
        Value::Array(_) => out.push((prefix.to_string(), v.to_string())),
        Value::String(s) => out.push((prefix.to_string(), s.clone())),
        Value::Number(n) => out.push((prefix.to_string(), n.to_string())),
        Value::Bool(b) => out.push((prefix.to_string(), (*b as u8).to_string())),
        Value::Null => out.push((prefix.to_string(), String::new())),
    }
}

fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Writes DIR/<topic>.csv for every decodable topic; returns (topic, rows)
/// and the topics skipped (unknown types).
/// (topic, rows written) per CSV file, and the topics skipped.
pub type Exported = (Vec<(String, usize)>, Vec<String>);

pub fn export(bag: &Path, out: &Path) -> Result<Exported, String> {
    let meta_path = bag.join("metadata.yaml");
    let text = std::fs::read_to_string(&meta_path)
        .map_err(|e| format!("{}: {e} (is it a bag directory?)", meta_path.display()))?;
    let meta: serde_yaml::Value =
        serde_yaml::from_str(&text).map_err(|e| format!("{}: {e}", meta_path.display()))?;
    let files: Vec<String> = meta["rosbag2_bagfile_information"]["relative_file_paths"]
        .as_sequence()
        .ok_or_else(|| format!("{}: no relative_file_paths", meta_path.display()))?
        .iter()
        .filter_map(|v| v.as_str().map(String::from))
        .collect();
    // topic -> rows of (column, cell)
    let mut tables: BTreeMap<String, Vec<Vec<(String, String)>>> = BTreeMap::new();
    let mut skipped: Vec<String> = Vec::new();
    for f in &files {
        let path = bag.join(f);
        let buf = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let stream =
            mcap::MessageStream::new(&buf).map_err(|e| format!("{}: {e}", path.display()))?;
        for m in stream {
            let m = m.map_err(|e| format!("{}: {e}", path.display()))?;
            let ty = m
                .channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            let topic = m.channel.topic.clone();
            match decode_known(&ty, &m.data) {
                None => {
                    if !skipped.contains(&topic) {
                        skipped.push(topic);
                    }
                }
                Some(Err(e)) => {
                    return Err(format!(
                        "{}: a message on {topic} ({ty}) does not decode: {e}",
                        path.display()
                    ))
                }
                Some(Ok(v)) => {
                    let mut row = vec![
                        ("log_time_ns".to_string(), m.log_time.to_string()),
                        ("publish_time_ns".to_string(), m.publish_time.to_string()),
                    ];
                    flatten("", &v, &mut row);
                    tables.entry(topic).or_default().push(row);
                }
            }
        }
    }
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let mut written = Vec::new();
    for (topic, rows) in &tables {
        let mut cols: Vec<String> = Vec::new();
        for r in rows {
            for (c, _) in r {
                if !cols.contains(c) {
                    cols.push(c.clone());
                }
            }
        }
        let mut s = cols
            .iter()
            .map(|c| csv_cell(c))
            .collect::<Vec<_>>()
            .join(",");
        s.push('\n');
        for r in rows {
            let cells: BTreeMap<&str, &str> =
                r.iter().map(|(c, v)| (c.as_str(), v.as_str())).collect();
            s += &cols
                .iter()
                .map(|c| csv_cell(cells.get(c.as_str()).copied().unwrap_or("")))
                .collect::<Vec<_>>()
                .join(",");
            s.push('\n');
        }
        let name = topic.trim_start_matches('/').replace('/', "__");
        let p = out.join(format!("{name}.csv"));
        std::fs::write(&p, s).map_err(|e| format!("cannot write {}: {e}", p.display()))?;
        written.push((topic.clone(), rows.len()));
    }
    Ok((written, skipped))
}
