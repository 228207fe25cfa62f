//! No import circles among the modules of the workspace's library crates (the sim, this server,
//! the Rust client): a module may use the modules below it, never one that uses it back.
//!
//! A module is a top-level file or folder of a crate's `src`; an edge is a `crate::<module>`
//! path in its code (comments and `#[cfg(test)]` modules left out: tests may look anywhere).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

type Graph = BTreeMap<String, BTreeSet<String>>;

const CRATES: [&str; 3] = ["../sim/src", "src", "../../clients/rust/src"];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    for entry in entries {
        let path = entry.expect("readable directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The code of a file without comment lines and without its test module.
fn code(text: &str) -> String {
    let body = text.split("#[cfg(test)]").next().unwrap_or_default();
    body.lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Every module named after `crate::` in `code`, also inside `use crate::{a, b::c}` groups.
fn used_modules(code: &str) -> BTreeSet<String> {
    let mut used = BTreeSet::new();
    for (i, _) in code.match_indices("crate::") {
        let rest = &code[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let group = &group[..group.find('}').unwrap_or(group.len())];
            for item in group.split(',') {
                let name = item.trim().split("::").next().unwrap_or_default();
                used.insert(name.trim().to_string());
            }
        } else {
            let name: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            used.insert(name);
        }
    }
    used.retain(|m| !m.is_empty());
    used
}

fn graph(src: &Path) -> Graph {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    let mut graph = Graph::new();
    for file in files {
        let rel = file.strip_prefix(src).expect("under src");
        let first = rel.components().next().expect("a path");
        let module = first
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if module == "lib" || module == "main" {
            continue;
        }
        let text = std::fs::read_to_string(&file).expect("readable source");
        let deps = graph.entry(module.clone()).or_default();
        deps.extend(
            used_modules(&code(&text))
                .into_iter()
                .filter(|m| *m != module),
        );
    }
    let modules: BTreeSet<String> = graph.keys().cloned().collect();
    for deps in graph.values_mut() {
        deps.retain(|m| modules.contains(m));
    }
    graph
}

/// The modules that lie on a circle (each reaches itself), found by brute force: from every
/// module, walk everything it reaches.
fn on_circles(graph: &Graph) -> BTreeSet<String> {
    let reaches = |start: &String| {
        let mut seen = BTreeSet::new();
        let mut todo: Vec<&String> = graph[start].iter().collect();
        while let Some(m) = todo.pop() {
            if seen.insert(m.clone()) {
                todo.extend(graph[m].iter());
            }
        }
        seen
    };
    graph
        .keys()
        .filter(|m| reaches(m).contains(*m))
        .cloned()
        .collect()
}

#[test]
fn the_finder_sees_a_circle_and_a_use_group() {
    let used = used_modules("use crate::{config::X, error};\nfn f() { crate::geometry::y() }");
    assert_eq!(
        used,
        BTreeSet::from(["config".into(), "error".into(), "geometry".into()])
    );
    let mut g = Graph::new();
    g.insert("a".into(), BTreeSet::from(["b".into()]));
    g.insert("b".into(), BTreeSet::from(["a".into()]));
    g.insert("c".into(), BTreeSet::from(["a".into()]));
    assert_eq!(on_circles(&g), BTreeSet::from(["a".into(), "b".into()]));
}

#[test]
fn no_crate_has_an_import_circle() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for src in CRATES {
        let graph = graph(&root.join(src));
        assert!(graph.len() > 5, "{src}: too few modules found: {graph:?}");
        let circles = on_circles(&graph);
        assert!(
            circles.is_empty(),
            "{src}: modules on an import circle: {circles:?}"
        );
    }
}
