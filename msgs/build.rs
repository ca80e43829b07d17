//! Generates the Rust message types from the `.msg` files: `msg/` (this
//! package, `ftc_msgs`) and `deps/<pkg>/msg/` (copies of the standard ROS 2
//! Jazzy definitions the suite uses). The `.msg` files are the one source of
//! truth: field order and types of the generated serde structs are theirs,
//! which is what CDR (no field names on the wire) needs.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

struct Field {
    name: String,
    ty: String,
}

struct Constant {
    name: String,
    ty: String,
    value: String,
}

struct Msg {
    package: String,
    name: String,
    text: String,
    fields: Vec<Field>,
    constants: Vec<Constant>,
    deps: Vec<String>,
}

fn primitive(t: &str) -> Option<&'static str> {
    Some(match t {
        "bool" => "bool",
        "byte" | "uint8" | "char" => "u8",
        "int8" => "i8",
        "uint16" => "u16",
        "int16" => "i16",
        "uint32" => "u32",
        "int32" => "i32",
        "uint64" => "u64",
        "int64" => "i64",
        "float32" => "f32",
        "float64" => "f64",
        "string" | "wstring" => "std::string::String",
        _ => return None,
    })
}

/// (Rust type, dependency "pkg/Type" if not primitive)
fn rust_type(pkg: &str, t: &str) -> (String, Option<String>) {
    let (base, array) = match t.find('[') {
        Some(i) => (&t[..i], Some(&t[i + 1..t.len() - 1])),
        None => (t, None),
    };
    let base = base.split("<=").next().unwrap();
    let (inner, dep) = match primitive(base) {
        Some(p) => (p.to_string(), None),
        None => {
            let (p, n) = match base.split_once('/') {
                Some((p, n)) => (p.to_string(), n.to_string()),
                None => (pkg.to_string(), base.to_string()),
            };
            (format!("crate::{p}::{n}"), Some(format!("{p}/{n}")))
        }
    };
    let ty = match array {
        None => inner,
        Some("") => format!("Vec<{inner}>"),
        Some(b) if b.starts_with("<=") => format!("Vec<{inner}>"),
        Some(n) => format!("[{inner}; {n}]"),
    };
    (ty, dep)
}

fn parse(package: &str, name: &str, text: &str) -> Msg {
    let mut fields = Vec::new();
    let mut constants = Vec::new();
    let mut deps = Vec::new();
    for raw in text.lines() {
        let line = raw.split('#').next().unwrap().trim();
        if line.is_empty() {
            continue;
        }
        let mut it = line.splitn(2, char::is_whitespace);
        let t = it.next().unwrap();
        let rest = it.next().unwrap_or("").trim();
        if let Some((cname, value)) = rest.split_once('=') {
            constants.push(Constant {
                name: cname.trim().to_string(),
                ty: primitive(t)
                    .unwrap_or_else(|| panic!("{package}/{name}: constant of type {t}"))
                    .to_string(),
                value: value.trim().to_string(),
            });
            continue;
        }
        let fname = rest
            .split_whitespace()
            .next()
            .unwrap_or_else(|| panic!("{package}/{name}: bad line {raw:?}"));
        let (ty, dep) = rust_type(package, t);
        if let Some(d) = dep {
            if !deps.contains(&d) {
                deps.push(d);
            }
        }
        let fname = match fname {
            "type" | "match" | "loop" | "move" | "ref" | "self" | "struct" | "enum" | "fn"
            | "impl" | "mod" => {
                format!("r#{fname}")
            }
            f => f.to_string(),
        };
        fields.push(Field { name: fname, ty });
    }
    Msg {
        package: package.into(),
        name: name.into(),
        text: text.into(),
        fields,
        constants,
        deps,
    }
}

fn collect(dir: &Path, package: &str, out: &mut Vec<Msg>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "msg"))
        .collect();
    entries.sort();
    for p in entries {
        println!("cargo:rerun-if-changed={}", p.display());
        let name = p.file_stem().unwrap().to_str().unwrap().to_string();
        let text = std::fs::read_to_string(&p).unwrap();
        out.push(parse(package, &name, &text));
    }
}

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    println!("cargo:rerun-if-changed=msg");
    println!("cargo:rerun-if-changed=deps");
    let mut msgs = Vec::new();
    collect(&root.join("msg"), "ftc_msgs", &mut msgs);
    let mut dep_pkgs: Vec<PathBuf> = std::fs::read_dir(root.join("deps"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    dep_pkgs.sort();
    for d in dep_pkgs {
        let pkg = d.file_name().unwrap().to_str().unwrap().to_string();
        collect(&d.join("msg"), &pkg, &mut msgs);
    }
    let mut by_pkg: BTreeMap<String, Vec<&Msg>> = BTreeMap::new();
    for m in &msgs {
        by_pkg.entry(m.package.clone()).or_default().push(m);
    }
    let mut code = String::new();
    for (pkg, list) in &by_pkg {
        writeln!(
            code,
            "/// Types of the ROS 2 package `{pkg}`.\npub mod {pkg} {{"
        )
        .unwrap();
        for m in list {
            let doc: Vec<&str> = m
                .text
                .lines()
                .take_while(|l| l.starts_with('#'))
                .map(|l| l.trim_start_matches('#').trim())
                .collect();
            writeln!(code, "    /// `{}/msg/{}`: {}", pkg, m.name, doc.join(" ")).unwrap();
            writeln!(
                code,
                "    #[derive(Debug, PartialEq, Default, serde::Serialize, serde::Deserialize)]"
            )
            .unwrap();
            writeln!(code, "    pub struct {} {{", m.name).unwrap();
            for f in &m.fields {
                writeln!(code, "        pub {}: {},", f.name, f.ty).unwrap();
            }
            writeln!(code, "    }}").unwrap();
            // Clone field by field, and clone_from too (the derive's is
            // `*self = source.clone()`): a copy into a message kept for
            // reuse (the runner's last message per writer, the bus's
            // history) reuses its vectors' memory instead of allocating.
            writeln!(code, "    #[allow(clippy::clone_on_copy)]").unwrap();
            writeln!(code, "    impl Clone for {} {{", m.name).unwrap();
            writeln!(code, "        fn clone(&self) -> Self {{").unwrap();
            writeln!(code, "            Self {{").unwrap();
            for f in &m.fields {
                writeln!(code, "                {0}: self.{0}.clone(),", f.name).unwrap();
            }
            writeln!(code, "            }}").unwrap();
            writeln!(code, "        }}").unwrap();
            writeln!(code, "        fn clone_from(&mut self, source: &Self) {{").unwrap();
            if m.fields.is_empty() {
                writeln!(code, "            let _ = source;").unwrap();
            }
            for f in &m.fields {
                writeln!(
                    code,
                    "            self.{0}.clone_from(&source.{0});",
                    f.name
                )
                .unwrap();
            }
            writeln!(code, "        }}").unwrap();
            writeln!(code, "    }}").unwrap();
            writeln!(code, "    impl {} {{", m.name).unwrap();
            for c in &m.constants {
                let v = if c.ty == "std::string::String" {
                    format!("{:?}", c.value.trim_matches(|ch| ch == '"' || ch == '\''))
                } else {
                    c.value.clone()
                };
                let ty = if c.ty == "std::string::String" {
                    "&'static str"
                } else {
                    c.ty.as_str()
                };
                writeln!(code, "        pub const {}: {} = {};", c.name, ty, v).unwrap();
            }
            writeln!(code, "    }}").unwrap();
            writeln!(code, "    impl ros2_client::Message for {} {{}}", m.name).unwrap();
            let deps: Vec<String> = m.deps.iter().map(|d| format!("{d:?}")).collect();
            writeln!(
                code,
                "    impl crate::RosMsg for {} {{\n        const PACKAGE: &'static str = {:?};\n        const NAME: &'static str = {:?};\n        const DEFINITION: &'static str = {:?};\n        const DEPENDENCIES: &'static [&'static str] = &[{}];\n    }}",
                m.name,
                pkg,
                m.name,
                m.text,
                deps.join(", ")
            )
            .unwrap();
        }
        writeln!(code, "}}").unwrap();
    }
    // The registry of definitions, for schemas (rosbag2 MCAP) and checks.
    writeln!(
        code,
        "/// Every known message: (\"pkg/Type\", .msg text, direct dependencies)."
    )
    .unwrap();
    writeln!(
        code,
        "pub static DEFINITIONS: &[(&str, &str, &[&str])] = &["
    )
    .unwrap();
    for m in &msgs {
        let deps: Vec<String> = m.deps.iter().map(|d| format!("{d:?}")).collect();
        writeln!(
            code,
            "    ({:?}, {:?}, &[{}]),",
            format!("{}/{}", m.package, m.name),
            m.text,
            deps.join(", ")
        )
        .unwrap();
    }
    writeln!(code, "];").unwrap();
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap()).join("generated.rs");
    std::fs::write(out, code).unwrap();
}
