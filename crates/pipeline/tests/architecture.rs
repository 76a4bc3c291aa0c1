//! Architecture rules for the whole workspace, checked as an ordinary test.
//!
//! * **No module cycles**, so that a reader can follow the layers. Inside each crate
//!   (`crates/*/src`; `src/a.rs` or `src/a/mod.rs` is module `a`, `src/a/b.rs` is `a::b`), when
//!   module `a` refers to `b` (`crate::b::..`, `super::b::..`, `self::b::..` or a child by name,
//!   in paths and `use` trees), nothing that `b` refers to, directly or through other modules,
//!   may lead back to `a`. Using the crate root's or a parent's items is normal and not counted,
//!   nor is test code (`#[cfg(test)]` items, and modules declared `#[cfg(test)] mod name;`):
//!   tests may reach anywhere. Comments and literals are skipped.
//! * **Dependencies declared once**, so that there is one version of each crate in `Cargo.lock`
//!   and one place to upgrade it: every entry of a member's `[dependencies]`,
//!   `[dev-dependencies]` and `[build-dependencies]` (also `[target.'..'.*]`) is
//!   `name.workspace = true` or `name = { workspace = true, .. }`, with no `version`, `path` or
//!   `git` of its own.
//!
//! * **One way through the code**: outside the query crate, only the pipeline's query
//!   (`crates/pipeline/src/query.rs`, `Query::request`) builds a `GroundRequest` (a
//!   `GroundRequest {` literal or `GroundRequest::new`) in library and binary code (tests
//!   and examples may build their own); and no stage crate (`data`, `encoder`, `field`,
//!   `query`, `grasp`) depends on the scene generator `clipgrasp-synth`: what compares against
//!   generated ground truth lives in `clipgrasp-eval`.
//! * **Small files**: no file under a crate's `src/` over 1,200 lines, and the command-line
//!   crate (`crates/clipgrasp/src`) under 2,000 lines in all.
//!
//! All are std-only text scans, not full Rust or TOML parsers. `CLIPGRASP_ROOT` points the
//! checks at another tree.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fs;
use std::path::{Path, PathBuf};

/// A module path inside its crate; the crate root is the empty path.
type Mod = Vec<String>;
/// A path segment and the line it is on.
type Seg = (String, usize);

/// The workspace root: `CLIPGRASP_ROOT`, or two folders above this crate.
fn workspace_root() -> PathBuf {
    if let Some(root) = std::env::var_os("CLIPGRASP_ROOT") {
        return PathBuf::from(root);
    }
    match option_env!("CARGO_MANIFEST_DIR") {
        Some(dir) => Path::new(dir).join("../.."),
        None => panic!("set CLIPGRASP_ROOT to the workspace root (or run under cargo)"),
    }
}

fn read(path: &Path) -> String {
    fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

fn list(dir: &Path) -> Vec<PathBuf> {
    let entries =
        fs::read_dir(dir).unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()));
    let mut paths: Vec<PathBuf> = entries
        .map(|e| {
            e.unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()))
                .path()
        })
        .collect();
    paths.sort();
    paths
}

/// `(folder name, folder)` of every `crates/*` that has a `Cargo.toml`.
fn crate_dirs(root: &Path) -> Vec<(String, PathBuf)> {
    let dirs = list(&root.join("crates")).into_iter();
    let dirs = dirs.filter(|p| p.join("Cargo.toml").is_file());
    dirs.map(|p| (p.file_name().expect("listed").to_string_lossy().into(), p))
        .collect()
}

// Module cycles --------------------------------------------------------------------------------

struct Tok {
    text: String,
    line: usize,
}

/// Identifiers, `::` and single punctuation characters of `src` with their (1-based) lines;
/// comments and string and char literals are skipped.
fn tokens(src: &str) -> Vec<Tok> {
    let c: Vec<char> = src.chars().collect();
    let starts = |i: usize, s: &str| s.chars().enumerate().all(|(k, x)| c.get(i + k) == Some(&x));
    let word = |i: usize| c.get(i).is_some_and(|x| x.is_alphanumeric() || *x == '_');
    // Just past the first `end` from `i` on (or the end of `src`).
    let past = |i: usize, end: &str| {
        let found = (i..c.len()).find(|&j| starts(j, end));
        Some(found.map_or(c.len(), |j| j + end.len()))
    };
    let (mut toks, mut line, mut i) = (Vec::new(), 1, 0);
    while i < c.len() {
        let start = i;
        // A raw string: `r"`, `r#"`, `br"`, ...: `c[r]` would be its `r`.
        let r = i + usize::from(matches!(c[i], 'b' | 'c') && starts(i + 1, "r"));
        let hashes = c[r + 1..].iter().take_while(|&&x| x == '#').count();
        let skip_to = if starts(i, "//") {
            past(i, "\n")
        } else if starts(i, "/*") {
            let mut nest = 0;
            while i < c.len() {
                let (open, close) = (starts(i, "/*"), starts(i, "*/"));
                nest += i32::from(open) - i32::from(close);
                i += if open || close { 2 } else { 1 };
                if nest == 0 {
                    break;
                }
            }
            Some(i)
        } else if c[r] == 'r' && !(i > 0 && word(i - 1)) && c.get(r + 1 + hashes) == Some(&'"') {
            past(r + 2 + hashes, &["\"", &"#".repeat(hashes)].concat())
        } else if c[i] == '"' {
            i += 1;
            while i < c.len() && c[i] != '"' {
                i += if c[i] == '\\' { 2 } else { 1 };
            }
            Some(i + 1)
        } else if c[i] == '\'' && (starts(i + 1, "\\") || starts(i + 2, "'")) {
            past(if c[i + 1] == '\\' { i + 3 } else { i + 2 }, "'") // not a lifetime or label
        } else {
            None
        };
        match skip_to {
            Some(end) => i = end,
            None if word(i) => i = (i..=c.len()).find(|&j| !word(j)).expect("ends"),
            None => i += if starts(i, "::") { 2 } else { 1 },
        }
        i = i.min(c.len());
        if skip_to.is_none() && !c[start].is_whitespace() {
            toks.push(Tok {
                text: c[start..i].iter().collect(),
                line,
            });
        }
        line += c[start..i].iter().filter(|&&x| x == '\n').count();
    }
    toks
}

fn at(toks: &[Tok], i: usize) -> &str {
    toks.get(i).map_or("", |t| t.text.as_str())
}

fn is_ident(w: &str) -> bool {
    w.chars()
        .next()
        .is_some_and(|c| c.is_alphabetic() || c == '_')
}

/// What one file says about other modules.
#[derive(Default)]
struct Parsed {
    /// The module paths it names, made absolute, each segment with its line.
    refs: Vec<Vec<Seg>>,
    /// Children declared `#[cfg(test)] mod name;`.
    test_children: Vec<String>,
}

/// The references in `src`, the file of module `file`, to the `modules` of its crate.
fn parse(src: &str, file: &[String], modules: &BTreeSet<Mod>) -> Parsed {
    let toks = tokens(src);
    let mut parsed = Parsed::default();
    let mut inline: Vec<(String, usize)> = Vec::new(); // `mod name {` and its brace depth
    let (mut depth, mut i) = (0, 0);
    let cfg_test = ["#", "[", "cfg", "(", "test", ")", "]"];
    while i < toks.len() {
        let scope: Mod = file
            .iter()
            .cloned()
            .chain(inline.iter().map(|m| m.0.clone()))
            .collect();
        match at(&toks, i) {
            "#" if (0..7).all(|k| at(&toks, i + k) == cfg_test[k]) => {
                i = skip_item(&toks, i + 7, &mut parsed.test_children);
                continue;
            }
            "{" => depth += 1,
            "}" => {
                if inline.last().is_some_and(|m| m.1 == depth) {
                    inline.pop();
                }
                depth = depth.saturating_sub(1);
            }
            "mod" if at(&toks, i + 2) == "{" => {
                inline.push((at(&toks, i + 1).to_string(), depth + 1));
            }
            "use" => {
                let mut paths = Vec::new();
                i = use_tree(&toks, i + 1, Vec::new(), &mut paths);
                let paths = paths.iter().filter_map(|p| absolute(p, &scope, modules));
                parsed.refs.extend(paths);
                continue;
            }
            w if is_ident(w)
                && at(&toks, i + 1) == "::"
                && (i == 0 || at(&toks, i - 1) != "::") =>
            {
                let mut path = vec![(w.to_string(), toks[i].line)];
                while at(&toks, i + 1) == "::" && is_ident(at(&toks, i + 2)) {
                    path.push((at(&toks, i + 2).to_string(), toks[i + 2].line));
                    i += 2;
                }
                parsed.refs.extend(absolute(&path, &scope, modules));
            }
            _ => {}
        }
        i += 1;
    }
    parsed
}

/// The index after the item at `toks[i]` (with its attributes), at its `;` or closing brace.
/// A `mod name;` goes to `test_children`.
fn skip_item(toks: &[Tok], mut i: usize, test_children: &mut Vec<String>) -> usize {
    let mut nest = 0;
    while i < toks.len() {
        match at(toks, i) {
            "mod" if nest == 0 && at(toks, i + 2) == ";" => {
                test_children.push(at(toks, i + 1).to_string());
            }
            "(" | "[" | "{" => nest += 1,
            "}" if nest == 1 => return i + 1,
            ";" if nest == 0 => return i + 1,
            ")" | "]" | "}" => nest -= 1,
            _ => {}
        }
        i += 1;
    }
    i
}

/// Adds the paths of the use tree at `toks[i]` (under `prefix`) to `out`; returns the index
/// after the tree.
fn use_tree(toks: &[Tok], mut i: usize, mut prefix: Vec<Seg>, out: &mut Vec<Vec<Seg>>) -> usize {
    loop {
        match at(toks, i) {
            "::" => i += 1,
            "{" => {
                i += 1;
                while !matches!(at(toks, i), "}" | "") {
                    let next = use_tree(toks, i, prefix.clone(), out).max(i + 1);
                    i = if at(toks, next) == "," {
                        next + 1
                    } else {
                        next
                    };
                }
                return i + 1;
            }
            w if is_ident(w) => {
                prefix.push((w.to_string(), toks[i].line));
                i += if at(toks, i + 1) == "as" { 3 } else { 1 };
                if at(toks, i) != "::" {
                    out.push(prefix);
                    return i;
                }
            }
            _ => {
                out.push(prefix); // `*`, or something unexpected
                return i + 1;
            }
        }
    }
}

/// The absolute form of `path`, written in module `scope`; `None` if it does not start in this
/// crate (another crate, a type, a local item).
fn absolute(path: &[Seg], scope: &[String], modules: &BTreeSet<Mod>) -> Option<Vec<Seg>> {
    let first = path.first()?.0.as_str();
    let keyword = matches!(first, "crate" | "self" | "super");
    if !keyword && !modules.contains(&[scope, &[first.to_string()]].concat()) {
        return None;
    }
    let scope = scope.iter().map(|s| (s.clone(), 0));
    let mut abs: Vec<Seg> = if first == "crate" {
        Vec::new()
    } else {
        scope.collect()
    };
    for (seg, line) in path {
        match seg.as_str() {
            "crate" | "self" => {}
            "super" => drop(abs.pop()),
            _ => abs.push((seg.clone(), *line)),
        }
    }
    Some(abs)
}

/// The modules that module `from` refers to (the longest prefix of each path that is a module),
/// with the line of each reference, leaving out `from` itself and its ancestors.
fn edges_from(from: &Mod, parsed: &Parsed, modules: &BTreeSet<Mod>) -> Vec<(Mod, usize)> {
    let resolve = |path: &Vec<Seg>| {
        (1..=path.len()).rev().find_map(|k| {
            let m: Mod = path[..k].iter().map(|s| s.0.clone()).collect();
            modules.contains(&m).then(|| (m, path[k - 1].1))
        })
    };
    let edges = parsed.refs.iter().filter_map(resolve);
    edges.filter(|(to, _)| !from.starts_with(to)).collect()
}

/// The `.rs` files under `dir` by module; `src/bin` is left out, and `lib.rs` is the root when
/// there is also a `main.rs`.
fn collect_modules(src: &Path, dir: &Path, files: &mut BTreeMap<Mod, PathBuf>) {
    if !dir.is_dir() {
        return; // a crate without `src`
    }
    for path in list(dir) {
        let rel = path.strip_prefix(src).expect("listed under src");
        if path.is_dir() && rel != Path::new("bin") {
            collect_modules(src, &path, files);
        }
        if path.extension().is_none_or(|e| e != "rs") {
            continue;
        }
        let mut m: Mod = rel
            .with_extension("")
            .iter()
            .map(|s| s.to_string_lossy().into())
            .collect();
        if m.last().is_some_and(|l| l == "mod") || m == ["lib"] || m == ["main"] {
            m.pop();
        }
        if !(m.is_empty() && files.contains_key(&m)) {
            files.insert(m, path); // `lib.rs` is listed before `main.rs`
        }
    }
}

/// The shortest path `from -> .. -> to`.
fn shortest_path(adj: &BTreeMap<Mod, BTreeSet<Mod>>, from: &Mod, to: &Mod) -> Option<Vec<Mod>> {
    let mut prev: BTreeMap<&Mod, &Mod> = BTreeMap::new();
    let mut queue = VecDeque::from([from]);
    while let Some(m) = queue.pop_front() {
        for next in adj.get(m).into_iter().flatten() {
            if next != from && !prev.contains_key(next) {
                prev.insert(next, m);
                queue.push_back(next);
            }
        }
    }
    let mut path = vec![to.clone()];
    while path.last() != Some(from) {
        path.push((*prev.get(path.last().expect("non-empty"))?).clone());
    }
    path.reverse();
    Some(path)
}

/// Every module cycle of every crate, as `crate: a -> b -> a` and the references.
fn module_cycles(root: &Path) -> Vec<String> {
    let mut report = Vec::new();
    for (name, dir) in crate_dirs(root) {
        let mut files = BTreeMap::new();
        collect_modules(&dir.join("src"), &dir.join("src"), &mut files);
        let modules: BTreeSet<Mod> = files.keys().cloned().collect();
        let mut parsed = BTreeMap::new();
        let mut test_roots = Vec::new();
        for (m, file) in &files {
            let p = parse(&read(file), m, &modules);
            test_roots.extend(
                p.test_children
                    .iter()
                    .map(|c| [m, &[c.clone()][..]].concat()),
            );
            parsed.insert(m, p);
        }
        let live = |m: &Mod| !test_roots.iter().any(|t| m.starts_with(t));
        let mut lines: BTreeMap<(Mod, Mod), BTreeSet<usize>> = BTreeMap::new();
        let mut adj: BTreeMap<Mod, BTreeSet<Mod>> = BTreeMap::new();
        for (&from, p) in parsed.iter().filter(|(m, _)| live(m)) {
            for (to, line) in edges_from(from, p, &modules)
                .into_iter()
                .filter(|e| live(&e.0))
            {
                adj.entry(from.clone()).or_default().insert(to.clone());
                lines.entry((from.clone(), to)).or_default().insert(line);
            }
        }
        // A shortest cycle through each edge on one, so that every such edge is reported.
        let mut cycles = BTreeSet::new();
        for (from, to) in lines.keys() {
            if let Some(back) = shortest_path(&adj, to, from) {
                let mut cycle = [&[from.clone()][..], &back[..back.len() - 1]].concat();
                let first = cycle
                    .iter()
                    .enumerate()
                    .min_by_key(|e| e.1)
                    .expect("non-empty")
                    .0;
                cycle.rotate_left(first);
                cycles.insert([&cycle[..], &cycle[..1]].concat());
            }
        }
        for cycle in cycles {
            let names: Vec<String> = cycle.iter().map(|m| m.join("::")).collect();
            let mut msg = vec![format!("{name}: {}", names.join(" -> "))];
            for (k, pair) in cycle.windows(2).enumerate() {
                let file = files[&pair[0]].strip_prefix(root).expect("under the root");
                let at = &lines[&(pair[0].clone(), pair[1].clone())];
                let at: Vec<String> = at.iter().map(ToString::to_string).collect();
                let (from, to) = (&names[k], &names[k + 1]);
                msg.push(format!(
                    "    {from} -> {to}: {}:{}",
                    file.display(),
                    at.join(", ")
                ));
            }
            report.push(msg.join("\n"));
        }
    }
    report
}

#[test]
fn no_module_cycles() {
    let cycles = module_cycles(&workspace_root());
    assert!(
        cycles.is_empty(),
        "module cycles (move what both sides need into a lower module, or merge them):\n{}",
        cycles.join("\n")
    );
}

// Dependencies declared once -------------------------------------------------------------------

/// `(byte index, char, bracket depth after it)` of the characters of `s` outside strings.
fn unquoted(s: &str) -> Vec<(usize, char, i32)> {
    let (mut quote, mut depth, mut out) = (None, 0, Vec::new());
    for (i, c) in s.char_indices() {
        if let Some(q) = quote {
            quote = quote.filter(|_| c != q);
            continue;
        }
        depth += match c {
            '[' | '{' => 1,
            ']' | '}' => -1,
            _ => 0,
        };
        quote = Some(c).filter(|c| matches!(c, '"' | '\''));
        out.push((i, c, depth));
    }
    out
}

fn strip_comment(line: &str) -> &str {
    unquoted(line)
        .iter()
        .find(|x| x.1 == '#')
        .map_or(line, |x| &line[..x.0])
}

/// For a table header: `Some(None)` for a dependency table, `Some(Some(name))` for
/// `[dependencies.name]`, `None` for any other table.
fn dependency_table(header: &str) -> Option<Option<String>> {
    let mut h = header.trim_start_matches('[').trim_end_matches(']').trim();
    if let Some(rest) = h.strip_prefix("target.") {
        let end = match rest.chars().next() {
            Some(q @ ('\'' | '"')) => rest[1..].find(q)? + 2, // a quoted target has dots
            _ => rest.find('.')?,
        };
        h = rest[end..].strip_prefix('.')?;
    }
    let (kind, name) = h.split_once('.').map_or((h, None), |(k, n)| (k, Some(n)));
    let name = name.map(|n| n.trim().trim_matches(['"', '\'']).to_string());
    matches!(
        kind.trim(),
        "dependencies" | "dev-dependencies" | "build-dependencies"
    )
    .then_some(name)
}

/// The dependencies in one `Cargo.toml` that are not taken from the workspace.
fn undeclared_deps(toml: &str) -> Vec<String> {
    // name -> (has `workspace = true`, has its own `version`, `path` or `git`)
    let mut deps: BTreeMap<String, (bool, bool)> = BTreeMap::new();
    let mut note = |dep: &str, key: &str, value: &str| {
        let e = deps
            .entry(dep.trim().trim_matches('"').to_string())
            .or_default();
        match key.trim() {
            "workspace" => e.0 |= value.trim() == "true",
            "version" | "path" | "git" => e.1 = true,
            _ => {}
        }
    };
    let (mut table, mut lines) = (None, toml.lines());
    while let Some(line) = lines.next() {
        let mut entry = strip_comment(line).to_string();
        while unquoted(&entry).last().is_some_and(|x| x.2 > 0) {
            let Some(more) = lines.next() else { break };
            entry = entry + " " + strip_comment(more); // a value over several lines
        }
        let entry = entry.trim();
        if entry.starts_with('[') {
            table = dependency_table(entry);
            continue;
        }
        let (Some(table), Some((key, value))) = (&table, entry.split_once('=')) else {
            continue;
        };
        let inline = value
            .trim()
            .strip_prefix('{')
            .and_then(|v| v.strip_suffix('}'));
        match (table, key.split_once('.'), inline) {
            (Some(dep), _, _) => note(dep, key, value),
            (None, Some((dep, key)), _) => note(dep, key, value),
            (None, None, None) => note(key, "version", value),
            (None, None, Some(inline)) => {
                let commas = unquoted(inline)
                    .into_iter()
                    .filter(|x| x.1 == ',' && x.2 == 0);
                let mut start = 0;
                for cut in commas.map(|x| x.0).chain([inline.len()]) {
                    if let Some((k, v)) = inline[start..cut].split_once('=') {
                        note(key, k, v);
                    }
                    start = cut + 1;
                }
            }
        }
    }
    deps.into_iter()
        .filter(|(_, (ws, own))| !ws || *own)
        .map(|(name, _)| name)
        .collect()
}

/// `crates/x/Cargo.toml: name` for every dependency not taken from the workspace.
fn dependency_offenders(root: &Path) -> Vec<String> {
    let deps = crate_dirs(root).into_iter().map(|(name, dir)| {
        let deps = undeclared_deps(&read(&dir.join("Cargo.toml"))).into_iter();
        deps.map(move |dep| format!("crates/{name}/Cargo.toml: {dep}"))
    });
    deps.flatten().collect()
}

#[test]
fn dependencies_declared_once_in_the_workspace() {
    let offenders = dependency_offenders(&workspace_root());
    assert!(
        offenders.is_empty(),
        "dependencies with a version or path of their own (declare them in the root Cargo.toml's \
         [workspace.dependencies] and use `name.workspace = true`):\n{}",
        offenders.join("\n")
    );
}

// One way through the code ---------------------------------------------------------------------

/// `line` of every place in `src` that builds a `GroundRequest` (comments and literals
/// skipped; a return type `-> GroundRequest {` or `impl GroundRequest {` is no build).
fn ground_request_builds(src: &str) -> Vec<usize> {
    let toks = tokens(src);
    let before = |i: usize, k: usize| if i >= k { at(&toks, i - k) } else { "" };
    (0..toks.len())
        .filter(|&i| {
            let literal = at(&toks, i + 1) == "{"
                && !(before(i, 1) == ">" && before(i, 2) == "-")
                && !matches!(before(i, 1), "impl" | "for");
            at(&toks, i) == "GroundRequest"
                && (literal || (at(&toks, i + 1) == "::" && at(&toks, i + 2) == "new"))
        })
        .map(|i| toks[i].line)
        .collect()
}

/// The `.rs` files under `dir`, recursively.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for p in list(&d) {
            if p.is_dir() {
                todo.push(p);
            } else if p.extension().is_some_and(|e| e == "rs") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

#[test]
fn only_the_pipelines_query_builds_ground_requests() {
    let root = workspace_root();
    let mut offenders = Vec::new();
    for (name, dir) in crate_dirs(&root) {
        if name == "query" {
            continue; // the type's own crate (a `within` query grounds its object first)
        }
        for f in rust_files(&dir.join("src")) {
            let rel = f.strip_prefix(&root).unwrap_or(&f).display().to_string();
            if rel.ends_with("crates/pipeline/src/query.rs") {
                continue;
            }
            for line in ground_request_builds(&read(&f)) {
                offenders.push(format!("{rel}:{line}"));
            }
        }
    }
    assert!(
        offenders.is_empty(),
        "a GroundRequest built outside clipgrasp_pipeline::query (hand a `Query` over and call \
         `Query::request` instead):\n{}",
        offenders.join("\n")
    );
}

/// The names in the `[dependencies]` table of a `Cargo.toml`.
fn normal_dependencies(toml: &str) -> Vec<String> {
    let mut in_deps = false;
    let mut out = Vec::new();
    for line in toml.lines().map(strip_comment).map(str::trim) {
        if line.starts_with('[') {
            in_deps = line == "[dependencies]";
            continue;
        }
        if let (true, Some((key, _))) = (in_deps, line.split_once('=')) {
            let name = key.split('.').next().unwrap_or("").trim().trim_matches('"');
            out.push(name.to_string());
        }
    }
    out
}

#[test]
fn no_stage_crate_depends_on_the_generator() {
    let root = workspace_root();
    let mut offenders = Vec::new();
    for stage in ["data", "encoder", "field", "query", "grasp"] {
        let toml = read(&root.join("crates").join(stage).join("Cargo.toml"));
        if normal_dependencies(&toml)
            .iter()
            .any(|d| d == "clipgrasp-synth")
        {
            offenders.push(format!("crates/{stage}"));
        }
    }
    assert!(
        offenders.is_empty(),
        "stage crates that depend on clipgrasp-synth (ground-truth comparisons belong in \
         clipgrasp-eval): {offenders:?}"
    );
}

#[test]
fn files_stay_small() {
    let root = workspace_root();
    let lines = |f: &Path| read(f).lines().count();
    let mut long = Vec::new();
    for (_, dir) in crate_dirs(&root) {
        for f in rust_files(&dir.join("src")) {
            let n = lines(&f);
            if n > 1200 {
                long.push(format!(
                    "{} ({n} lines)",
                    f.strip_prefix(&root).unwrap_or(&f).display()
                ));
            }
        }
    }
    assert!(long.is_empty(), "files over 1,200 lines: {long:?}");
    let cli: usize = rust_files(&root.join("crates/clipgrasp/src"))
        .iter()
        .map(|f| lines(f))
        .sum();
    assert!(
        cli < 2000,
        "the command-line crate has {cli} lines: move stage logic into the pipeline"
    );
}

// The checks' own tests ------------------------------------------------------------------------

/// The modules that `src`, the file of module `file`, refers to, as `module@line`.
fn targets(src: &str, file: &str, modules: &[&str]) -> Vec<String> {
    let m = |s: &str| -> Mod {
        s.split("::")
            .filter(|s| !s.is_empty())
            .map(String::from)
            .collect()
    };
    let modules: BTreeSet<Mod> = modules.iter().map(|s| m(s)).chain([Vec::new()]).collect();
    let edges = edges_from(&m(file), &parse(src, &m(file), &modules), &modules);
    let edges = edges.into_iter();
    edges
        .map(|(to, line)| format!("{}@{line}", to.join("::")))
        .collect()
}

#[test]
fn parser_reads_grouped_use_trees() {
    let src = "use crate::{a::X, b::{Y,
                   c::{self, Z}}};
               use crate::{d as b};
               fn f() { crate::a::g(); }";
    let got = targets(src, "x", &["a", "b", "b::c", "d", "x"]);
    assert_eq!(got, ["a@1", "b@1", "b::c@2", "b::c@2", "d@3", "a@4"]);
}

#[test]
fn parser_resolves_super_self_and_children() {
    let mods = ["a", "a::b", "a::c", "d"];
    let src = "use super::c::X;\nuse super::Y;\nfn f() { super::super::d::g(); }";
    assert_eq!(targets(src, "a::b", &mods), ["a::c@1", "d@3"]); // `super::Y` is the parent
    let src = "use super::d::X;\nuse self::b::Z;";
    assert_eq!(targets(src, "a", &mods), ["d@1", "a::b@2"]);
    let src = "use a::X;\nfn f() { d::g(); Vec::<u8>::new(); }"; // children by name
    assert_eq!(targets(src, "", &mods), ["a@1", "d@2"]);
    let src = "mod node {\n    use super::super::b::X;\n    use super::Y;\n}\nuse super::a::Z;";
    assert_eq!(targets(src, "a::c", &mods), ["a::b@2"]);
}

#[test]
fn parser_skips_cfg_test_code() {
    let src = "#[cfg(test)]
               mod tests {
                   use crate::b::X;
                   fn g() { if x { crate::c::h() } }
               }
               #[cfg(test)]
               #[allow(dead_code)]
               fn t() -> [u8; 2] { crate::c::k() }
               use crate::d::Y;";
    assert_eq!(targets(src, "a", &["a", "b", "c", "d"]), ["d@9"]);
    let modules = BTreeSet::from([vec![], vec!["t".to_string()]]);
    let parsed = parse("#[cfg(test)]\npub(crate) mod t;\nmod u;", &[], &modules);
    assert_eq!(parsed.test_children, ["t"]);
}

#[test]
fn parser_skips_comments_and_literals() {
    let src = r###"// crate::a::x
        /// [`crate::a`]
        /* crate::a /* nested */ crate::a */ //! x
        let s = "crate::a::x \" crate::a"; let q = '"'; let r = r#"crate::a ""#;
        fn f<'a>(x: &'a str) -> bool { x.contains('/') && crate::b::f('\'') }
        let b = br"\"; crate::b::g(); let s = "x";"###;
    assert_eq!(targets(src, "c", &["a", "b", "c"]), ["b@5", "b@6"]);
}

/// A tree under the temporary folder with `files` (path, text) in it.
fn fake_tree(name: &str, files: &[(&str, &str)]) -> PathBuf {
    let root = std::env::temp_dir().join(format!("clipgrasp-arch-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&root);
    for (path, text) in files {
        let path = root.join(path);
        fs::create_dir_all(path.parent().expect("a file in a folder")).expect("create a folder");
        fs::write(&path, text).expect("write a file");
    }
    root
}

#[test]
fn module_cycles_pass_and_fail_on_a_fake_tree() {
    let mut files = vec![
        ("crates/x/Cargo.toml", ""),
        (
            "crates/x/src/lib.rs",
            "pub mod a;\npub mod b;\n#[cfg(test)]\nmod testing;",
        ),
        (
            "crates/x/src/a/mod.rs",
            "pub mod c;\nuse crate::b::B;\nuse c::C;",
        ),
        (
            "crates/x/src/a/c.rs",
            "use super::super::b::B;\npub struct C;",
        ),
        ("crates/x/src/testing.rs", "use crate::a::C;"),
        (
            "crates/x/src/b.rs",
            "pub struct B;\n#[cfg(test)]\nmod tests { use crate::a::A; }",
        ),
    ];
    let root = fake_tree("cycles-pass", &files);
    assert_eq!(module_cycles(&root), Vec::<String>::new());
    let _ = fs::remove_dir_all(&root);
    let b = "use crate::testing::T;\nuse crate::{\n    a::c::C};\nfn f() { crate::a::c::g() }";
    files.push(("crates/x/src/b.rs", b));
    let root = fake_tree("cycles-fail", &files);
    let cycles = module_cycles(&root);
    let _ = fs::remove_dir_all(&root);
    let want = "x: a::c -> b -> a::c
    a::c -> b: crates/x/src/a/c.rs:1
    b -> a::c: crates/x/src/b.rs:3, 4";
    assert_eq!(cycles, [want]);
}

#[test]
fn dependency_check_passes_and_fails_on_a_fake_tree() {
    let good = r#"
        [package]
        name = "good"
        version = "1"

        [dependencies]
        a.workspace = true
        b = { workspace = true, features = [
            "version", # a comment
        ] }
        c = { workspace = true, optional = true }

        [target.'cfg(unix)'.dev-dependencies]
        d.workspace = true

        [[bin]]
        name = "good"
        path = "src/main.rs"
    "#;
    let bad = r#"
        [dependencies]
        e = "1"
        f = { path = "../f" }
        [build-dependencies]
        g = { version = "1", workspace = true }
        [dependencies.h]
        version = "1"
        [dependencies.i]
        workspace = true
        [target."x.y".dependencies]
        j.version = "1"
        k = { workspace = true, path = "../k" }
    "#;
    let root = fake_tree(
        "deps",
        &[
            ("crates/good/Cargo.toml", good),
            ("crates/bad/Cargo.toml", bad),
        ],
    );
    let offenders = dependency_offenders(&root);
    let _ = fs::remove_dir_all(&root);
    let want = ["e", "f", "g", "h", "j", "k"].map(|d| format!("crates/bad/Cargo.toml: {d}"));
    assert_eq!(offenders, want);
}

#[test]
fn builders_of_ground_requests_are_found_in_code_only() {
    let src = "// GroundRequest::new(\"x\") in a comment\n\
               let a = \"GroundRequest { text }\";\n\
               fn f() -> GroundRequest { GroundRequest::new(t) }\n\
               impl GroundRequest {}\n\
               let r = GroundRequest {\n text };\n\
               fn g(r: &GroundRequest) {}";
    assert_eq!(ground_request_builds(src), vec![3, 5]);
}

#[test]
fn normal_dependencies_are_read_from_their_table() {
    let toml = "[package]\nname = \"x\"\n[dependencies]\nclipgrasp-core.workspace = true\n\
                serde = { workspace = true } # a comment\n[dev-dependencies]\nclipgrasp-synth.workspace = true\n";
    assert_eq!(normal_dependencies(toml), ["clipgrasp-core", "serde"]);
}
