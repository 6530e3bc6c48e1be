//! Rules on the library's own source that review would otherwise have to catch.

use std::path::{Path, PathBuf};

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let path = entry.path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// Data a user hands in (files, options, observations) reaches code all over `src/`: an
/// `.unwrap()` there is a panic waiting for bad input. Invariants use `.expect("why it holds")`
/// and everything else returns a typed error.
#[test]
fn no_unwrap_in_library_or_cli_code() {
    let mut files = Vec::new();
    rust_files(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
        &mut files,
    );
    assert!(files.len() > 20, "found only {} source files", files.len());
    let mut found = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for (i, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or_default();
            if code.contains(".unwrap()") {
                found.push(format!("{}:{}: {}", file.display(), i + 1, line.trim()));
            }
        }
    }
    assert!(found.is_empty(), "unwrap() in src/:\n{}", found.join("\n"));
}

/// The top-level modules of `src/` that `src/<path>` belongs to (`agent` for
/// `src/agent/dqn.rs`, `config` for `src/config.rs`); the crate root and the binary are none.
fn top_level_module(src: &Path, file: &Path) -> Option<String> {
    let first = file.strip_prefix(src).ok()?.components().next()?;
    let name = first
        .as_os_str()
        .to_str()?
        .trim_end_matches(".rs")
        .to_string();
    (!matches!(name.as_str(), "lib" | "main")).then_some(name)
}

/// The layers read bottom-up (env → buffer/nn → repr → agents → training loop → CLI): no
/// top-level module of the library reaches, through `crate::` paths, one that reaches it back.
#[test]
fn top_level_modules_import_each_other_in_no_circle() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut edges: std::collections::BTreeMap<String, std::collections::BTreeSet<String>> =
        Default::default();
    for file in &files {
        let Some(module) = top_level_module(&src, file) else {
            continue;
        };
        let deps = edges.entry(module.clone()).or_default();
        for line in std::fs::read_to_string(file).unwrap().lines() {
            let code = line.split("//").next().unwrap_or_default();
            for (i, _) in code.match_indices("crate::") {
                let rest = &code[i + "crate::".len()..];
                let name: String = rest
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
                if !name.is_empty() && name != module {
                    deps.insert(name);
                }
            }
        }
    }
    assert!(edges.len() > 10, "found only {} modules", edges.len());
    // Depth-first search for a back edge; the path to it is the circle.
    fn visit(
        m: &str,
        edges: &std::collections::BTreeMap<String, std::collections::BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut std::collections::BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(at) = path.iter().position(|p| p == m) {
            let mut circle = path[at..].to_vec();
            circle.push(m.to_string());
            return Some(circle);
        }
        if !done.insert(m.to_string()) {
            return None;
        }
        path.push(m.to_string());
        for dep in edges.get(m).into_iter().flatten() {
            if edges.contains_key(dep)
                && let Some(circle) = visit(dep, edges, path, done)
            {
                return Some(circle);
            }
        }
        path.pop();
        None
    }
    let mut done = Default::default();
    for m in edges.keys() {
        if let Some(circle) = visit(m, &edges, &mut Vec::new(), &mut done) {
            panic!(
                "top-level modules import each other: {}",
                circle.join(" → ")
            );
        }
    }
}

/// The longest function a reader should have to hold in mind; longer ones are split into
/// named steps.
const MAX_FUNCTION_LINES: usize = 150;

/// No function in `src/` is longer than [`MAX_FUNCTION_LINES`], from its `fn` line to the
/// closing brace at the same indentation.
#[test]
fn no_function_in_src_is_over_150_lines() {
    let mut files = Vec::new();
    rust_files(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
        &mut files,
    );
    let mut long = Vec::new();
    let mut functions = 0;
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            let code = line.trim_start();
            let indent = line.len() - code.len();
            let is_fn = [
                "fn ",
                "pub fn ",
                "pub(crate) fn ",
                "const fn ",
                "pub const fn ",
            ]
            .iter()
            .any(|p| code.starts_with(p));
            // A declaration without a body (a trait method) ends at its `;`.
            let Some(open) = lines[i..]
                .iter()
                .position(|l| l.trim_end().ends_with('{') || l.trim_end().ends_with(';'))
            else {
                continue;
            };
            if !is_fn || lines[i + open].trim_end().ends_with(';') {
                continue;
            }
            functions += 1;
            let close = lines[i + open + 1..].iter().position(|l| {
                let t = l.trim_start();
                t.starts_with('}') && l.len() - t.len() == indent
            });
            let length = close.map_or(lines.len() - i, |c| open + c + 2);
            if length > MAX_FUNCTION_LINES {
                long.push(format!("{}:{}: {length} lines", file.display(), i + 1));
            }
        }
    }
    assert!(functions > 500, "found only {functions} functions");
    assert!(
        long.is_empty(),
        "functions over {MAX_FUNCTION_LINES} lines:\n{}",
        long.join("\n")
    );
}
