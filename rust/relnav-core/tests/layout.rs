//! The crate's layout rules (docs/architecture.md), checked on its own source: no
//! dependency cycle between the modules of `src/` (every `crate::` path outside the unit
//! tests counts, not only `use` lines), the filter interface (`filter/mod.rs`) names no
//! implementation, and no source file is much over 800 lines, tests aside.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

/// Longest non-test part of a source file.
const MAX_LINES: usize = 800;

/// Every `.rs` file under `dir`.
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in fs::read_dir(dir).expect("src/ is readable") {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// `src/filter/mod.rs` → `filter`, `src/filter/ukf.rs` → `filter::ukf`, `src/lib.rs` → `lib`.
fn module_name(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    parts.join("::")
}

/// The file without its unit tests and without comment lines.
fn code_of(text: &str) -> String {
    let body = text.split("#[cfg(test)]\nmod tests").next().unwrap();
    body.lines().filter(|l| !l.trim_start().starts_with("//")).collect::<Vec<_>>().join("\n")
}

/// The longest known module each `crate::a::b::...` path names (its own module excluded).
fn dependencies(me: &str, code: &str, known: &BTreeSet<String>) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut paths: Vec<Vec<String>> = Vec::new();
    for (i, _) in code.match_indices("crate::") {
        let rest = &code[i + "crate::".len()..];
        let segments: Vec<String> = rest
            .split("::")
            .map(|s| s.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect::<String>())
            .take_while(|s| !s.is_empty())
            .collect();
        paths.push(segments);
    }
    // inside a module directory's mod.rs, `use child::...` names a child module
    for line in code.lines() {
        if let Some(rest) = line.trim_start().strip_prefix("use ") {
            let first: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            let child = if me.is_empty() { first.clone() } else { format!("{me}::{first}") };
            if known.contains(&child) {
                let mut p: Vec<String> = me.split("::").map(String::from).collect();
                p.push(first);
                paths.push(p);
            }
        }
    }
    for segments in paths {
        for n in (1..=segments.len()).rev() {
            let name = segments[..n].join("::");
            if known.contains(&name) {
                if name != me {
                    out.insert(name);
                }
                break;
            }
        }
    }
    out
}

fn cycle_from(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        u: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, bool>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(u.to_string(), true); // open
        path.push(u.to_string());
        for v in &graph[u] {
            match state.get(v.as_str()) {
                Some(true) => {
                    let start = path.iter().position(|p| p == v).unwrap();
                    let mut cycle = path[start..].to_vec();
                    cycle.push(v.clone());
                    return Some(cycle);
                }
                Some(false) => {}
                None => {
                    if let Some(c) = visit(v, graph, state, path) {
                        return Some(c);
                    }
                }
            }
        }
        path.pop();
        state.insert(u.to_string(), false); // done
        None
    }
    let mut state = BTreeMap::new();
    for u in graph.keys() {
        if !state.contains_key(u) {
            if let Some(c) = visit(u, graph, &mut state, &mut Vec::new()) {
                return Some(c);
            }
        }
    }
    None
}

fn graph_and_sizes() -> (BTreeMap<String, BTreeSet<String>>, BTreeMap<String, usize>) {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let known: BTreeSet<String> = files.iter().map(|f| module_name(&src, f)).collect();
    let mut graph = BTreeMap::new();
    let mut sizes = BTreeMap::new();
    for f in &files {
        let me = module_name(&src, f);
        let text = fs::read_to_string(f).expect("a source file is readable");
        let code = code_of(&text);
        sizes.insert(me.clone(), text.split("#[cfg(test)]\nmod tests").next().unwrap().lines().count());
        // lib.rs only declares and re-exports; its re-exports name every layer
        let deps = if me == "lib" { BTreeSet::new() } else { dependencies(&me, &code, &known) };
        graph.insert(me, deps);
    }
    (graph, sizes)
}

#[test]
fn no_dependency_cycle_between_modules() {
    let (graph, _) = graph_and_sizes();
    assert!(graph.len() > 15 && graph["filter::ukf"].contains("filter::common"), "the scan found the modules: {graph:?}");
    if let Some(c) = cycle_from(&graph) {
        panic!("dependency cycle between relnav-core modules: {}", c.join(" → "));
    }
}

#[test]
fn the_filter_interface_names_no_implementation() {
    let (graph, _) = graph_and_sizes();
    let named: Vec<&String> =
        graph["filter"].iter().filter(|d| ["filter::mekf", "filter::ukf", "filter::any"].contains(&d.as_str())).collect();
    assert!(named.is_empty(), "filter/mod.rs depends on {named:?}");
    for implementation in ["filter::mekf", "filter::ukf"] {
        assert!(graph[implementation].contains("filter"), "{implementation} implements the trait of filter/mod.rs");
    }
    let both: Vec<&String> =
        graph.iter().filter(|(_, d)| d.contains("filter::mekf") && d.contains("filter::ukf")).map(|(m, _)| m).collect();
    assert_eq!(both, ["filter::any"], "only filter::any names both filters");
}

#[test]
fn no_source_file_over_800_lines_tests_aside() {
    let (_, sizes) = graph_and_sizes();
    let long: Vec<_> = sizes.iter().filter(|(_, &n)| n > MAX_LINES).collect();
    assert!(long.is_empty(), "over {MAX_LINES} lines outside the unit tests: {long:?}");
}
