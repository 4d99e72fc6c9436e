//! The shape checks `cargo xtask tidy` makes inside each crate: no import circle between its
//! files (a file naming `crate::b` while `b` names it back, directly or round a longer loop),
//! and no function longer than [`MAX_FN_LINES`] outside [`LONG_FUNCTIONS`], which names each
//! exception and why; and one type per name across the workspace, so that a name a newcomer
//! meets means one thing wherever it is met.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::Context as _;

/// Lines a function may span, its signature and closing brace included.
pub const MAX_FN_LINES: usize = 100;

/// The functions allowed to be longer: (file under `crates/`, function, why). Empty: an entry
/// is a debt that says why it is owed, and the list only shrinks.
pub const LONG_FUNCTIONS: &[(&str, &str, &str)] = &[];

/// The `.rs` files of one crate's `src/`, with their module paths (`a::b`; the crate's root
/// file is the empty path).
fn modules(src: &Path) -> anyhow::Result<Vec<(String, PathBuf)>> {
    let mut out = Vec::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in
            std::fs::read_dir(&dir).with_context(|| format!("reading {}", dir.display()))?
        {
            let path = entry?.path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let rel = path.strip_prefix(src)?.with_extension("");
            let mut parts: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if parts
                .last()
                .is_some_and(|p| p == "mod" || p == "lib" || p == "main")
            {
                parts.pop();
            }
            out.push((parts.join("::"), path));
        }
    }
    out.sort();
    Ok(out)
}

/// The text of a file without its comments, string and character literals (each replaced by
/// spaces, so that lines keep their numbers), and without its test module.
fn code_only(text: &str) -> String {
    let b = text.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    let blank = |out: &mut Vec<u8>, c: u8| out.push(if c == b'\n' { b'\n' } else { b' ' });
    while i < b.len() {
        let rest = &b[i..];
        if rest.starts_with(b"//") {
            while i < b.len() && b[i] != b'\n' {
                out.push(b' ');
                i += 1;
            }
        } else if rest.starts_with(b"/*") {
            while i < b.len() && !b[i..].starts_with(b"*/") {
                blank(&mut out, b[i]);
                i += 1;
            }
            out.extend_from_slice(b"  ");
            i += 2;
        } else if rest.starts_with(b"r#\"") || rest.starts_with(b"r\"") {
            let hashes = rest[1..].iter().take_while(|c| **c == b'#').count();
            let close: Vec<u8> = std::iter::once(b'"')
                .chain(std::iter::repeat_n(b'#', hashes))
                .collect();
            let start = 2 + hashes;
            out.extend(std::iter::repeat_n(b' ', start));
            i += start;
            while i < b.len() && !b[i..].starts_with(&close) {
                blank(&mut out, b[i]);
                i += 1;
            }
            out.extend(std::iter::repeat_n(b' ', close.len()));
            i += close.len();
        } else if b[i] == b'"' {
            out.push(b' ');
            i += 1;
            while i < b.len() && b[i] != b'"' {
                if b[i] == b'\\' {
                    out.push(b' ');
                    i += 1;
                }
                if i < b.len() {
                    blank(&mut out, b[i]);
                    i += 1;
                }
            }
            out.push(b' ');
            i += 1;
        } else if b[i] == b'\'' && (rest.get(2) == Some(&b'\'') || rest.get(1) == Some(&b'\\')) {
            // A character literal ('{', '\n'), not a lifetime.
            let len = rest[1..]
                .iter()
                .position(|c| *c == b'\'')
                .map_or(1, |p| p + 2);
            out.extend(std::iter::repeat_n(b' ', len));
            i += len;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    let code = String::from_utf8_lossy(&out).into_owned();
    match code.find("#[cfg(test)]") {
        Some(k) => code[..k].to_owned(),
        None => code,
    }
}

/// The modules of `known` that `code` (the file of module `this`) names through `crate::` or
/// `super::`, deepest first.
fn named(this: &str, code: &str, known: &BTreeSet<String>) -> BTreeSet<String> {
    let parent = this.rsplit_once("::").map_or("", |(p, _)| p);
    let mut out = BTreeSet::new();
    for (prefix, base) in [("crate::", ""), ("super::", parent)] {
        for (k, _) in code.match_indices(prefix) {
            // `a::super::` or `foo_crate::` are not these paths.
            let before = code[..k].chars().next_back();
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let path: String = code[k + prefix.len()..]
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
                .collect();
            let mut segments: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
            loop {
                let candidate = std::iter::once(base)
                    .chain(segments.iter().copied())
                    .filter(|s| !s.is_empty())
                    .collect::<Vec<_>>()
                    .join("::");
                if known.contains(&candidate) {
                    out.insert(candidate);
                    break;
                }
                if segments.pop().is_none() {
                    break;
                }
            }
        }
    }
    out.remove(this);
    out
}

/// The circles in a graph of modules, each as its modules in order.
fn circles(edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    let mut found = BTreeSet::new();
    for start in edges.keys() {
        // Depth-first from `start`, reporting paths that come back to it.
        let mut stack = vec![(start.clone(), vec![start.clone()])];
        while let Some((at, path)) = stack.pop() {
            for next in edges.get(&at).into_iter().flatten() {
                if next == start {
                    let mut circle = path.clone();
                    // One rotation of each circle: from its smallest module.
                    let k = (0..circle.len()).min_by_key(|&i| &circle[i]).unwrap_or(0);
                    circle.rotate_left(k);
                    found.insert(circle);
                } else if !path.contains(next) && next > start {
                    let mut longer = path.clone();
                    longer.push(next.clone());
                    stack.push((next.clone(), longer));
                }
            }
        }
    }
    found.into_iter().collect()
}

/// Each function's name, first line and number of lines in `code`.
fn functions(code: &str) -> Vec<(String, usize, usize)> {
    let lines: Vec<&str> = code.lines().collect();
    let mut out = Vec::new();
    for (n, line) in lines.iter().enumerate() {
        let Some(k) = line.find("fn ") else { continue };
        if k > 0
            && line[..k]
                .chars()
                .next_back()
                .is_some_and(|c| c.is_alphanumeric() || c == '_')
        {
            continue;
        }
        let name: String = line[k + 3..]
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        if name.is_empty() {
            continue;
        }
        // The body: from the first `{` after the signature (none before a `;`: a declaration)
        // to its matching `}`.
        let mut depth = 0usize;
        let mut opened = false;
        'scan: for (m, l) in lines.iter().enumerate().skip(n) {
            let from = if m == n { k } else { 0 };
            for c in l[from..].chars() {
                match c {
                    ';' if !opened => break 'scan,
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' if opened => {
                        depth -= 1;
                        if depth == 0 {
                            out.push((name.clone(), n + 1, m - n + 1));
                            break 'scan;
                        }
                    }
                    _ => {}
                }
            }
        }
    }
    out
}

/// The types a file declares at its top level (structs, enums, unions, traits, aliases), with
/// their lines. Items inside functions, impls and test modules are indented, so left out.
fn types(code: &str) -> Vec<(String, usize)> {
    let mut out = Vec::new();
    for (k, line) in code.lines().enumerate() {
        let mut rest = line;
        if let Some(r) = rest.strip_prefix("pub") {
            rest = match r.strip_prefix('(') {
                Some(r) => r.split_once(')').map_or("", |(_, r)| r),
                None => r,
            }
            .trim_start();
        }
        for keyword in ["struct ", "enum ", "union ", "trait ", "type "] {
            if let Some(r) = rest.strip_prefix(keyword) {
                let name: String = r
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                if !name.is_empty() {
                    out.push((name, k + 1));
                }
            }
        }
    }
    out
}

/// The checks over every crate under `crates/`, and over `xtask` itself.
pub fn check(root: &Path, problems: &mut Vec<String>) -> anyhow::Result<()> {
    let mut allowed_seen = BTreeSet::new();
    let mut declared: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut dirs = vec![root.join("xtask")];
    for entry in std::fs::read_dir(root.join("crates"))? {
        dirs.push(entry?.path());
    }
    for dir in dirs {
        let src = dir.join("src");
        if !src.is_dir() {
            continue;
        }
        let files = modules(&src)?;
        let known: BTreeSet<String> = files.iter().map(|(m, _)| m.clone()).collect();
        let mut edges = BTreeMap::new();
        for (module, path) in &files {
            let code = code_only(&std::fs::read_to_string(path)?);
            if !module.is_empty() {
                let mut to = named(module, &code, &known);
                to.remove("");
                edges.insert(module.clone(), to);
            }
            let file = path.strip_prefix(root)?.display().to_string();
            for (name, line) in types(&code) {
                declared
                    .entry(name)
                    .or_default()
                    .push(format!("{file}:{line}"));
            }
            for (name, line, len) in functions(&code) {
                if len <= MAX_FN_LINES {
                    continue;
                }
                if LONG_FUNCTIONS
                    .iter()
                    .any(|(f, n, _)| *f == file && *n == name)
                {
                    allowed_seen.insert((file.clone(), name));
                    continue;
                }
                problems.push(format!(
                    "{file}:{line}: fn {name} is {len} lines (at most {MAX_FN_LINES}, or an entry in LONG_FUNCTIONS saying why)"
                ));
            }
        }
        let name = dir
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        for circle in circles(&edges) {
            let mut shown = circle.clone();
            shown.push(circle[0].clone());
            problems.push(format!(
                "{name}: the files import each other round a circle: {}",
                shown.join(" → ")
            ));
        }
    }
    for (name, places) in declared {
        if places.len() > 1 {
            problems.push(format!(
                "type {name} is declared {} times ({}): one type per name, so rename all but one",
                places.len(),
                places.join(", ")
            ));
        }
    }
    for (file, function, _) in LONG_FUNCTIONS {
        if !allowed_seen.contains(&((*file).to_owned(), (*function).to_owned())) {
            problems.push(format!(
                "LONG_FUNCTIONS names {file} fn {function}, which is no longer long (or gone): remove the entry"
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circles_are_found_once_and_functions_measured_without_strings_or_comments() {
        let edges: BTreeMap<String, BTreeSet<String>> = [
            ("a", vec!["b"]),
            ("b", vec!["c"]),
            ("c", vec!["a"]),
            ("d", vec!["a"]),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v.into_iter().map(str::to_owned).collect()))
        .collect();
        assert_eq!(circles(&edges), vec![vec!["a", "b", "c"]]);
        let code = code_only(
            "fn f() {\n    let s = \"}}}\"; // }\n    let c = '}';\n}\n#[cfg(test)]\nfn g() {\n}\n",
        );
        assert_eq!(functions(&code), vec![("f".to_owned(), 1, 4)]);
        let known: BTreeSet<String> = ["x", "x::y", "z"].into_iter().map(str::to_owned).collect();
        let to = named(
            "x::y",
            &code_only("use crate::z::Thing; use super::Other;"),
            &known,
        );
        assert_eq!(to, ["x", "z"].into_iter().map(str::to_owned).collect());
        let code = code_only(
            "pub struct A;\npub(crate) enum B {}\ntrait C {}\nimpl C for A {\n    type D = A;\n}\n// struct E\n",
        );
        let names: Vec<String> = types(&code).into_iter().map(|(n, _)| n).collect();
        assert_eq!(names, ["A", "B", "C"]);
    }
}
