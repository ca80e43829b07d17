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
