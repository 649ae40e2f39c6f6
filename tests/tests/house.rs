//! The house drawn from its own sources, checked: ARCHITECTURE.md's crate
//! table names exactly the dependencies the manifests declare, no crate
//! holds more than a third of the Rust lines, and inside every crate the
//! modules import each other without a circle.
//!
//! Module edges are read from the code (`crate::m…` and `crate::{m, …}`
//! paths outside comments and test modules) between a crate's top-level
//! modules; a child module using its parent is not an edge, and neither is
//! the crate root, which only declares and re-exports.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("the workspace root").to_path_buf()
}

/// The workspace members' directories, plus the Python package (its own
/// workspace, but code of this house).
fn member_dirs() -> Vec<String> {
    let manifest = fs::read_to_string(root().join("Cargo.toml")).unwrap();
    let line = manifest.lines().find(|l| l.trim_start().starts_with("members")).expect("a members list");
    let list = &line[line.find('[').unwrap() + 1..line.rfind(']').unwrap()];
    let mut dirs: Vec<String> = list.split(',').map(|s| s.trim().trim_matches('"').to_string()).collect();
    dirs.push("python".into());
    dirs
}

/// A manifest's package name and its `rlflow-*` normal dependencies.
fn manifest(dir: &str) -> (String, BTreeSet<String>) {
    let text = fs::read_to_string(root().join(dir).join("Cargo.toml")).unwrap();
    let (mut name, mut deps, mut section) = (String::new(), BTreeSet::new(), String::new());
    for line in text.lines().map(str::trim) {
        if line.starts_with('[') {
            section = line.trim_matches(|c| c == '[' || c == ']').to_string();
        } else if section == "package" && line.starts_with("name") && name.is_empty() {
            name = line.split('"').nth(1).unwrap().to_string();
        } else if section == "dependencies" && line.starts_with("rlflow-") {
            let dep = line.split([' ', '.', '=']).next().unwrap();
            deps.insert(dep.to_string());
        }
    }
    (name, deps)
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for e in entries.map(Result::unwrap) {
        let p = e.path();
        if p.is_dir() {
            if p.file_name().is_some_and(|n| n != "target") {
                rust_files(&p, out);
            }
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

fn lines_of(dir: &str) -> usize {
    let mut files = Vec::new();
    rust_files(&root().join(dir), &mut files);
    files.iter().map(|f| fs::read_to_string(f).unwrap().lines().count()).sum()
}

#[test]
fn the_architecture_table_is_the_manifests() {
    let doc = fs::read_to_string(root().join("ARCHITECTURE.md")).unwrap();
    let mut table = BTreeMap::new();
    for row in doc.lines().filter(|l| l.starts_with("| `rlflow-")) {
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        let name = cells[1].trim_matches('`').to_string();
        let deps: BTreeSet<String> = cells[3]
            .split(',')
            .map(|d| d.trim().trim_matches('`').to_string())
            .filter(|d| d.starts_with("rlflow-"))
            .collect();
        assert!(table.insert(name.clone(), deps).is_none(), "{name} is in the table twice");
    }
    let mut manifests = BTreeMap::new();
    for dir in member_dirs() {
        let (name, deps) = manifest(&dir);
        manifests.insert(name, deps);
    }
    assert_eq!(
        table.keys().collect::<Vec<_>>(),
        manifests.keys().collect::<Vec<_>>(),
        "ARCHITECTURE.md's crate table lists other crates than the workspace"
    );
    for (name, deps) in &manifests {
        assert_eq!(&table[name], deps, "{name}: ARCHITECTURE.md says one thing, its Cargo.toml another");
    }
}

#[test]
fn no_crate_holds_more_than_a_third_of_the_lines() {
    let lines: Vec<(String, usize)> = member_dirs().into_iter().map(|d| (d.clone(), lines_of(&d))).collect();
    let total: usize = lines.iter().map(|(_, n)| n).sum();
    for (dir, n) in &lines {
        eprintln!("{dir:8} {n:6} {:5.1}%", 100.0 * *n as f64 / total as f64);
    }
    for (dir, n) in &lines {
        assert!(3 * n <= total, "{dir} holds {n} of {total} lines, more than a third");
    }
}

/// The code of a file without comments and without its test module.
fn code(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for line in text.lines() {
        let line = match line.find("//") {
            // A `//` inside a string ("http://…") is rare in this code and
            // cuts only the rest of that line.
            Some(i) => &line[..i],
            None => line,
        };
        out.push_str(line);
        out.push('\n');
    }
    match test_module_start(&out) {
        Some(i) => out[..i].to_string(),
        None => out,
    }
}

/// Where `#[cfg(test)] mod NAME {` starts (the inline test module).
fn test_module_start(code: &str) -> Option<usize> {
    let mut from = 0;
    while let Some(i) = code[from..].find("#[cfg(test)]") {
        let at = from + i;
        let rest = code[at + "#[cfg(test)]".len()..].trim_start();
        if rest.starts_with("mod ") && rest.split('\n').next().is_some_and(|l| l.contains('{')) {
            return Some(at);
        }
        from = at + 1;
    }
    None
}

/// Names of the files `#[cfg(test)] mod NAME;` brings in.
fn test_files(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(i) = code[from..].find("#[cfg(test)]") {
        let at = from + i + "#[cfg(test)]".len();
        let rest = code[at..].trim_start();
        if let Some(decl) = rest.strip_prefix("mod ") {
            let name: String = decl.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            if decl[name.len()..].trim_start().starts_with(';') {
                out.push(name);
            }
        }
        from = at;
    }
    out
}

/// The first identifiers of every `crate::` path in `code`.
fn crate_paths(code: &str) -> Vec<String> {
    let ident = |s: &str| s.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect::<String>();
    let mut out = Vec::new();
    let bytes = code.as_bytes();
    for (i, _) in code.match_indices("crate::") {
        if i > 0 && (bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_') {
            continue;
        }
        let rest = &code[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // `crate::{a, b::c, d::{e, f}}`: the first identifier of each item.
            let (mut depth, mut start) = (1, true);
            for (j, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' => {
                        depth -= 1;
                        if depth == 0 {
                            break;
                        }
                    }
                    ',' if depth == 1 => start = true,
                    c if start && depth == 1 && (c.is_alphanumeric() || c == '_') => {
                        out.push(ident(&group[j..]));
                        start = false;
                    }
                    _ => {}
                }
            }
        } else {
            out.push(ident(rest));
        }
    }
    out
}

/// Edges between the top-level modules of the crate in `dir`.
fn module_graph(dir: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let src = dir.join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.retain(|f| !f.starts_with(src.join("bin")));
    // Files that only tests compile.
    let mut test_only = BTreeSet::new();
    for f in &files {
        let text = code(&fs::read_to_string(f).unwrap());
        let stem = f.file_stem().unwrap().to_str().unwrap();
        let base = if stem == "mod" || stem == "lib" || stem == "main" {
            f.parent().unwrap().to_path_buf()
        } else {
            f.with_extension("")
        };
        for name in test_files(&text) {
            test_only.insert(base.join(format!("{name}.rs")));
            test_only.insert(base.join(name).join("mod.rs"));
        }
    }
    let top = |f: &Path| -> Option<String> {
        let rel = f.strip_prefix(&src).unwrap();
        let first = rel.components().next()?.as_os_str().to_str()?.trim_end_matches(".rs").to_string();
        (!matches!(first.as_str(), "lib" | "main")).then_some(first)
    };
    let modules: BTreeSet<String> = files.iter().filter_map(|f| top(f)).collect();
    let mut graph: BTreeMap<String, BTreeSet<String>> = modules.iter().map(|m| (m.clone(), BTreeSet::new())).collect();
    for f in files.iter().filter(|f| !test_only.iter().any(|t| f.starts_with(t))) {
        let Some(from) = top(f) else { continue };
        for to in crate_paths(&code(&fs::read_to_string(f).unwrap())) {
            if to != from && modules.contains(&to) {
                graph.get_mut(&from).unwrap().insert(to);
            }
        }
    }
    graph
}

/// A circle of `graph`, if it has one.
fn circle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(m.to_string(), 1);
        path.push(m.to_string());
        for next in &graph[m] {
            match state.get(next.as_str()).copied().unwrap_or(0) {
                1 => {
                    let from = path.iter().position(|p| p == next).unwrap();
                    let mut c = path[from..].to_vec();
                    c.push(next.clone());
                    return Some(c);
                }
                0 => {
                    if let Some(c) = visit(next, graph, state, path) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        path.pop();
        state.insert(m.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in graph.keys() {
        if state.get(m).copied().unwrap_or(0) == 0 {
            if let Some(c) = visit(m, graph, &mut state, &mut Vec::new()) {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn no_crate_has_an_import_circle_between_its_modules() {
    let mut edges = 0;
    for dir in member_dirs() {
        let graph = module_graph(&root().join(&dir));
        edges += graph.values().map(BTreeSet::len).sum::<usize>();
        if let Some(c) = circle(&graph) {
            panic!("{dir}: the modules import each other in a circle: {}", c.join(" → "));
        }
    }
    // The reader sees the edges it should (a reader that saw none would pass).
    assert!(edges > 40, "only {edges} module edges found");
}

#[test]
fn the_reader_finds_circles_and_skips_comments_and_tests() {
    assert_eq!(crate_paths("use crate::{a::X, b, c::{d, e}};\nlet y = crate::f::g();"), ["a", "b", "c", "f"]);
    assert_eq!(crate_paths("rlflow_crate::x; $crate::y"), ["y"]);
    let c = code("use crate::a; // crate::b\n/// [`crate::c`]\n#[cfg(test)]\nmod tests {\n use crate::d;\n}\n");
    assert_eq!(crate_paths(&c), ["a"]);
    assert_eq!(test_files("#[cfg(test)]\nmod tests;\nmod real;"), ["tests"]);
    let g = |edges: &[(&str, &str)]| {
        let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (a, b) in edges {
            g.entry(a.to_string()).or_default().insert(b.to_string());
            g.entry(b.to_string()).or_default();
        }
        g
    };
    assert_eq!(circle(&g(&[("a", "b"), ("b", "c"), ("c", "a")])).unwrap(), ["a", "b", "c", "a"]);
    assert!(circle(&g(&[("a", "b"), ("b", "c"), ("a", "c")])).is_none());
}
