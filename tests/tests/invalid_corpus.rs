//! Every file in params/invalid/ is refused with an error that names the
//! parameter the file's `# expect-param:` line gives and contains its
//! `# expect-message:` text.

use ftc_params::{ParamFile, ParamMap, Scenario};

#[test]
fn every_invalid_file_is_refused_with_its_reason() {
    let dir = ftc_tests::repo().join("params/invalid");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "yaml") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let want_param = text
            .lines()
            .find_map(|l| l.strip_prefix("# expect-param: "))
            .expect("expect-param line");
        let want_msg = text
            .lines()
            .find_map(|l| l.strip_prefix("# expect-message: "))
            .expect("expect-message line");
        let result =
            ParamFile::parse(&text, "FILE").and_then(|f| Scenario::from_file(&f, &ParamMap::new()));
        let err = match result {
            Ok(_) => panic!("{} was accepted", path.display()),
            Err(e) => e,
        };
        assert_eq!(err.param, want_param, "{}: {err}", path.display());
        assert!(
            err.to_string().contains(want_msg),
            "{}: {err} lacks '{want_msg}'",
            path.display()
        );
        assert!(
            !err.to_string().contains('\n'),
            "{}: error is not one line",
            path.display()
        );
        n += 1;
    }
    assert!(n >= 30, "only {n} invalid files");
}

#[test]
fn shipped_scenarios_are_valid() {
    for name in ["paper", "paper_as_printed", "paper_tuned", "general"] {
        ftc_tests::scenario(name, &[]);
    }
}
