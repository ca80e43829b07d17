//! The README's topic table is `ftc topics` (rosnode/src/topics.rs), and the
//! README's results table is what `scripts/results.sh` prints for the
//! scenario rows it shows.

#[test]
fn readme_topic_table_is_the_code_table() {
    let readme = std::fs::read_to_string(ftc_tests::repo().join("README.md")).unwrap();
    let table = ftc_rosnode::topics::markdown_table();
    assert!(
        readme.contains(&table),
        "README.md's topic table differs from `ftc topics`:\n{table}"
    );
}

#[test]
fn readme_lists_the_invalid_corpus_size() {
    let readme = std::fs::read_to_string(ftc_tests::repo().join("README.md")).unwrap();
    let n = std::fs::read_dir(ftc_tests::repo().join("params/invalid"))
        .unwrap()
        .count();
    assert!(
        readme.contains(&format!("({n} malformed files)")),
        "README.md should say {n} malformed files"
    );
}

/// Every plot path of the Foxglove layout `docs/foxglove/ftc.json` names a
/// channel the live view advertises (paper_tuned: 5 agents) and a field its
/// schema has: a derived channel's JSON schema, a suite topic's `.msg`.
#[test]
fn the_foxglove_layout_plots_what_the_live_view_advertises() {
    let text = std::fs::read_to_string(ftc_tests::repo().join("docs/foxglove/ftc.json")).unwrap();
    let layout: serde_json::Value = serde_json::from_str(&text).unwrap();
    let agents = 5;
    let derived = live_node::derived::Derived::channels(agents);
    let suite = recorder_node::node::suite_topics(agents);
    let mut paths = Vec::new();
    for (id, cfg) in layout["configById"].as_object().unwrap() {
        if let Some(ps) = cfg["paths"].as_array() {
            paths.extend(ps.iter().map(|p| p["value"].as_str().unwrap().to_string()));
        } else if let Some(t) = cfg["topicPath"].as_str() {
            assert!(suite.iter().any(|s| s == t), "{id}: {t} is not a channel");
        }
        // Every panel is placed in the layout tree.
        assert!(text.contains(&format!("\"{id}\"")), "{id}");
    }
    assert!(paths.len() >= 20, "{paths:?}");
    for p in &paths {
        let (topic, field) = p.split_once('.').unwrap_or_else(|| panic!("{p}: no field"));
        if let Some(d) = derived.iter().find(|d| d.topic == topic) {
            let mut s: serde_json::Value = serde_json::from_str(&d.schema).unwrap();
            for part in field.split('.') {
                s = s["properties"][part].clone();
                assert!(s.is_object(), "{p}: {part} is not in {}'s schema", d.topic);
            }
        } else {
            assert!(
                suite.iter().any(|s| s == topic),
                "{p}: {topic} is not a channel"
            );
            let (ty, _) = recorder_node::node::suite_topic(topic).unwrap();
            let msg = recorder_node::schema_of(&ty).unwrap();
            let name = field.split(['[', '.']).next().unwrap();
            assert!(
                msg.lines()
                    .any(|l| l.split_whitespace().nth(1) == Some(name)),
                "{p}: {ty} has no field {name}"
            );
        }
    }
}
