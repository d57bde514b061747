//! The code's layout follows the dataflow: no import cycle between the modules of `src/`,
//! and threads and channels only in `pipeline/` (and the binary, `cli/`).
//!
//! Read from the source text: every `crate::a::b` and `super::x` path outside comments and
//! test modules is an edge from the file's module to the longest module that path names.
//! A module's use of an ancestor (a reader using its parent's `open`) is not an edge: the
//! parent is the facade its children share.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The module path of a file under `src/` (`source/mod.rs` -> `source`).
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel.iter().map(|c| c.to_string_lossy().into()).collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    if parts == ["lib"] || parts == ["main"] {
        parts.clear();
    }
    parts
}

/// The code of a file without comments and without `#[cfg(test)]` modules.
fn code(text: &str) -> String {
    let mut out = String::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        let t = line.trim_start();
        if t.starts_with("//") {
            continue;
        }
        if t.starts_with("#[cfg(test)]") && lines.peek().is_some_and(|l| l.contains("mod ")) {
            // Skip the module: up to the brace that closes the one its line opens.
            let mut depth = 0i32;
            for l in lines.by_ref() {
                depth += l.matches('{').count() as i32 - l.matches('}').count() as i32;
                if depth <= 0 && l.contains('}') {
                    break;
                }
            }
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// Paths `prefix::a::b..` in `code`, as segment lists (lower-case segments only: modules).
fn paths_after(code: &str, prefix: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find(prefix) {
        let before = rest[..i].chars().last();
        rest = &rest[i + prefix.len()..];
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue;
        }
        let segs: Vec<String> = rest
            .split("::")
            .map_while(|s| {
                let s: String = s
                    .chars()
                    .take_while(|c| c.is_ascii_lowercase() || *c == '_' || c.is_ascii_digit())
                    .collect();
                (!s.is_empty()).then_some(s)
            })
            .collect();
        out.push(segs);
    }
    out
}

struct Layout {
    /// Module -> the modules it uses.
    edges: BTreeMap<String, BTreeSet<String>>,
    /// Module -> its code.
    code: BTreeMap<String, String>,
}

fn layout() -> Layout {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut code_of = BTreeMap::new();
    for f in &files {
        // The binary's modules (`cli/`) are a crate of their own.
        if f.strip_prefix(&src).unwrap().starts_with("cli") || f.ends_with("main.rs") {
            continue;
        }
        let m = module_of(&src, f).join("::");
        code_of.insert(m, code(&std::fs::read_to_string(f).unwrap()));
    }
    let known: BTreeSet<String> = code_of.keys().cloned().collect();
    let longest = |segs: &[String]| -> Option<String> {
        (1..=segs.len())
            .rev()
            .map(|k| segs[..k].join("::"))
            .find(|c| known.contains(c))
    };
    let mut edges = BTreeMap::new();
    for (m, code) in &code_of {
        let here: Vec<String> = m.split("::").map(String::from).collect();
        let mut deps = BTreeSet::new();
        for p in paths_after(code, "crate::") {
            deps.extend(longest(&p));
        }
        for p in paths_after(code, "super::") {
            let mut full = here[..here.len().saturating_sub(1)].to_vec();
            full.extend(p);
            deps.extend(longest(&full));
        }
        deps.retain(|d| d != m && !m.starts_with(&format!("{d}::")) && !d.is_empty());
        edges.insert(m.clone(), deps);
    }
    Layout {
        edges,
        code: code_of,
    }
}

/// Strongly connected components of more than one module (Tarjan).
fn cycles(edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct T<'a> {
        edges: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on: BTreeSet<&'a str>,
        out: Vec<Vec<String>>,
    }
    fn visit<'a>(t: &mut T<'a>, v: &'a str) {
        let n = t.index.len();
        t.index.insert(v, n);
        t.low.insert(v, n);
        t.stack.push(v);
        t.on.insert(v);
        for w in t.edges.get(v).into_iter().flatten() {
            let w = w.as_str();
            if !t.index.contains_key(w) {
                visit(t, w);
                let lw = t.low[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(lw);
            } else if t.on.contains(w) {
                let iw = t.index[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(iw);
            }
        }
        if t.low[v] == t.index[v] {
            let mut comp = Vec::new();
            while let Some(w) = t.stack.pop() {
                t.on.remove(w);
                comp.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort();
                t.out.push(comp);
            }
        }
    }
    let mut t = T {
        edges,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in edges.keys() {
        if !t.index.contains_key(v.as_str()) {
            visit(&mut t, v);
        }
    }
    t.out
}

#[test]
fn no_import_cycle_between_modules() {
    let l = layout();
    assert!(l.edges.len() > 40, "read only {} modules", l.edges.len());
    // The checker sees a cycle when there is one.
    let mut planted = l.edges.clone();
    planted
        .get_mut("cloud::voxel")
        .unwrap()
        .insert("pose::search".into());
    planted
        .get_mut("pose::search")
        .unwrap()
        .insert("cloud::voxel".into());
    assert!(!cycles(&planted).is_empty());
    let found = cycles(&l.edges);
    assert!(found.is_empty(), "import cycles: {found:?}");
}

#[test]
fn threads_and_channels_only_in_the_pipeline() {
    let l = layout();
    let needles = [
        "thread::spawn",
        "thread::scope",
        "thread::Builder",
        "crossbeam",
        "mpsc",
    ];
    for (m, code) in &l.code {
        if m == "pipeline" || m.starts_with("pipeline::") {
            continue;
        }
        for n in needles {
            assert!(!code.contains(n), "{m} uses {n}: threads live in pipeline/");
        }
    }
    assert!(
        l.code["pipeline"].contains("thread::"),
        "the checker reads the pipeline"
    );
}
