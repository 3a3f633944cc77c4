//! No two modules of any crate of the workspace import each other, directly or through
//! others (issue 17): every `crate::<module>` a module's code names (test modules aside) is
//! an edge, and each crate's graph has no cycle. One check for all crates (the services and
//! the launcher's three), so a new crate is one line below.
//! A module that needs a neighbour's data while the neighbour needs its functions takes the
//! data from a third module (`errors`, `paper_model`, `merge`). Between the crates cargo
//! refuses a cycle itself; that none depends back up (system <- experiments <- launcher) is
//! checked on their manifests.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Module name (path below `src/`, `::`-joined) -> its source without test modules.
fn modules(src: &Path) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            if p.extension().is_none_or(|x| x != "rs") {
                continue;
            }
            let rel = p.strip_prefix(src).unwrap().with_extension("");
            let mut name: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if name.last().is_some_and(|n| n == "mod") {
                name.pop();
            }
            let name = name.join("::");
            if name == "lib" || name == "main" || name.starts_with("bin") {
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap();
            let code = text.split("#[cfg(test)]").next().unwrap_or("").to_string();
            out.insert(name, code);
        }
    }
    out
}

/// The modules `code` names as `crate::a::b...` (the longest prefix that is a module) or in
/// `use crate::{a, b}`.
fn edges(code: &str, names: &BTreeSet<&str>) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(list) = rest.strip_prefix('{') {
            let end = list.find('}').unwrap_or(list.len());
            for item in list[..end].split(',') {
                let first = item.trim().split("::").next().unwrap_or("");
                if names.contains(first) {
                    out.insert(first.to_string());
                }
            }
            continue;
        }
        let path: String = rest
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
            .collect();
        let parts: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
        for k in (1..=parts.len()).rev() {
            let n = parts[..k].join("::");
            if names.contains(n.as_str()) {
                out.insert(n);
                break;
            }
        }
    }
    out
}

/// The module graph of the crate under `services/<dir>`, checked for a cycle (the panic
/// names it); returned for the callers' own checks.
fn acyclic_module_graph(dir: &str) -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(dir)
        .join("src");
    let mods = modules(&src);
    assert!(!mods.is_empty(), "no modules under {}", src.display());
    let names: BTreeSet<&str> = mods.keys().map(String::as_str).collect();
    let graph: BTreeMap<&str, BTreeSet<String>> = mods
        .iter()
        .map(|(m, code)| {
            let mut e = edges(code, &names);
            e.remove(m);
            (m.as_str(), e)
        })
        .collect();
    // Depth-first search for a back edge, reporting the cycle it closes.
    fn visit<'a>(
        m: &'a str,
        graph: &'a BTreeMap<&'a str, BTreeSet<String>>,
        path: &mut Vec<&'a str>,
        done: &mut BTreeSet<&'a str>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|p| *p == m) {
            let mut c: Vec<String> = path[i..].iter().map(|s| s.to_string()).collect();
            c.push(m.to_string());
            return Some(c);
        }
        if done.contains(m) {
            return None;
        }
        path.push(m);
        for n in &graph[m] {
            let n = graph.get_key_value(n.as_str()).map(|(k, _)| *k)?;
            if let Some(c) = visit(n, graph, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(m);
        None
    }
    let mut done = BTreeSet::new();
    for m in graph.keys() {
        let mut path = Vec::new();
        if let Some(c) = visit(m, &graph, &mut path, &mut done) {
            panic!("{dir}: modules import each other: {}", c.join(" -> "));
        }
    }
    graph.into_iter().map(|(m, e)| (m.to_string(), e)).collect()
}

#[test]
fn no_module_of_the_launcher_imports_itself_back() {
    acyclic_module_graph("navbox");
}

#[test]
fn no_module_of_the_system_crate_imports_itself_back() {
    let graph = acyclic_module_graph("system");
    // The check sees the edges it should: `launch` uses `supervise`.
    assert!(
        graph["launch"].contains("supervise"),
        "{:?}",
        graph["launch"]
    );
}

#[test]
fn no_module_of_the_experiments_crate_imports_itself_back() {
    let graph = acyclic_module_graph("experiments");
    // The check sees the edges it should: `evaluate` uses `errors`.
    assert!(
        graph["evaluate"].contains("errors"),
        "{:?}",
        graph["evaluate"]
    );
}

/// No crate depends back up: the system crate on neither the experiments nor the launcher,
/// the experiments on no launcher.
#[test]
fn no_crate_depends_back_up() {
    let manifest = |dir: &str| {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join(dir)
            .join("Cargo.toml");
        let text = std::fs::read_to_string(&p).unwrap();
        let v: toml::Value = toml::from_str(&text).unwrap();
        let mut deps: BTreeSet<String> = BTreeSet::new();
        for table in ["dependencies", "dev-dependencies", "build-dependencies"] {
            if let Some(t) = v.get(table).and_then(|t| t.as_table()) {
                deps.extend(t.keys().cloned());
            }
        }
        deps
    };
    let system = manifest("system");
    for above in ["navbox-experiments", "navbox"] {
        assert!(!system.contains(above), "navbox-system depends on {above}");
    }
    assert!(
        !manifest("experiments").contains("navbox"),
        "navbox-experiments depends on the launcher"
    );
    assert!(manifest("experiments").contains("navbox-system"));
}

#[test]
fn no_module_of_a_service_crate_imports_itself_back() {
    // (The protocol crate is one file, `lib.rs`: nothing to cycle.)
    for dir in [
        "common",
        "runtime",
        "trajectory",
        "imu-frontend",
        "nav-computer",
        "bridge",
    ] {
        acyclic_module_graph(dir);
    }
}

#[test]
fn no_module_of_the_receiver_imports_itself_back() {
    let graph = acyclic_module_graph("gnss-receiver");
    // The check sees the layers' edges: the loops use the world, the assembly the loops.
    assert!(
        graph["tracking::bank"].contains("sim::environment"),
        "{:?}",
        graph["tracking::bank"]
    );
    assert!(
        graph["receiver"].contains("tracking::bank"),
        "{:?}",
        graph["receiver"]
    );
}
