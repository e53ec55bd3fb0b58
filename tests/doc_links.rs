//! The repository's references resolve inside the repository.
//!
//! * Every relative link of the user docs (`README.md`, `CHANGELOG.md`, `docs/*.md`), with its
//!   `#anchor` when it points into a markdown file, reaches an existing file and heading.
//! * Every repository path those docs name (in prose, inline code or code blocks), and every one
//!   named in the comments of the source, config and script files, exists: a token such as
//!   `configs/swap8.toml` or `src/ggplc/` whose first component is a top-level folder of the
//!   repository (generated folders `target/` and `runs/` excepted), or which ends in a source
//!   extension. A `*` or `{…}` in a component, or a file named `x` (`configs/x.toml`), stands
//!   for any name: only the folder before it must exist.
//! * No file mentions the design notes or the folder beside the repository that the project
//!   started from: its users do not have them. Only this file names them.
//!
//! Run alone with `cargo test --release --test doc_links`; `tests/run_all.sh` runs it before the
//! test suite.

use std::collections::{BTreeSet, HashMap};
use std::fs;
use std::path::{Component, Path, PathBuf};

/// Mentions no file may contain.
const FORBIDDEN: [&str; 2] = ["DESIGN.md", "../shared"];

/// Folders that hold generated files, never checked in.
const GENERATED: [&str; 2] = ["target", "runs"];

/// Folders never scanned.
const SKIPPED_DIRS: [&str; 7] = [
    ".git",
    "target",
    "runs",
    "__pycache__",
    ".pytest_cache",
    ".venv",
    "node_modules",
];

/// Extensions of the files read as text.
const TEXT_EXT: [&str; 8] = ["md", "rs", "toml", "sh", "py", "txt", "waypoints", "yml"];

/// A path-like token whose last component ends in one of these names a repository file.
const SOURCE_EXT: [&str; 6] = ["rs", "toml", "md", "sh", "py", "png"];

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every text file under `root` (relative paths, sorted), skipping generated folders.
fn text_files(root: &Path) -> Vec<PathBuf> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
        let Ok(entries) = fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let path = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if path.is_dir() {
                if !SKIPPED_DIRS.contains(&name.as_str()) {
                    walk(root, &path, out);
                }
            } else {
                let ext = path.extension().and_then(|x| x.to_str()).unwrap_or("");
                let extensionless_script =
                    ext.is_empty() && dir.file_name() == Some(".ci".as_ref());
                if TEXT_EXT.contains(&ext) || extensionless_script {
                    out.push(path.strip_prefix(root).unwrap().to_path_buf());
                }
            }
        }
    }
    let mut out = Vec::new();
    walk(root, root, &mut out);
    out.sort();
    out
}

/// The user docs: `README.md`, `CHANGELOG.md` and `docs/*.md`.
fn user_docs(files: &[PathBuf]) -> Vec<PathBuf> {
    files
        .iter()
        .filter(|f| {
            let s = f.to_string_lossy();
            s == "README.md"
                || s == "CHANGELOG.md"
                || (s.starts_with("docs/") && s.ends_with(".md"))
        })
        .cloned()
        .collect()
}

/// Whether each line of markdown belongs to a fenced code block (its fences included).
fn fenced_lines(md: &str) -> Vec<bool> {
    let mut fence: Option<String> = None;
    let mut out = Vec::new();
    for line in md.lines() {
        let marker: String = line
            .trim_start()
            .chars()
            .take_while(|&c| c == '`' || c == '~')
            .collect();
        match &fence {
            Some(open) => {
                if marker.len() >= open.len() && marker.starts_with(&open[..1]) {
                    fence = None;
                }
                out.push(true);
            }
            None => {
                if marker.len() >= 3 {
                    fence = Some(marker);
                }
                out.push(fence.is_some());
            }
        }
    }
    out
}

/// Markdown split into prose and code: fenced blocks and inline code spans go to `code`, with
/// the rest to `prose`; line structure is kept in both.
fn split_code(md: &str) -> (String, String) {
    let (mut prose, mut code) = (String::new(), String::new());
    for (line, fenced) in md.lines().zip(fenced_lines(md)) {
        if fenced {
            code.push_str(line);
        } else {
            split_inline_code(line, &mut prose, &mut code);
        }
        prose.push('\n');
        code.push('\n');
    }
    (prose, code)
}

/// Prose without its link targets (`[text](target)` keeps `[text]`): the links are checked as
/// links, not again as path mentions.
fn without_link_targets(prose: &str) -> String {
    let mut out = String::new();
    let mut rest = prose;
    while let Some(i) = rest.find("](") {
        out.push_str(&rest[..=i]);
        let after = &rest[i + 2..];
        match closing_paren(after) {
            Some(end) => rest = &after[end + 1..],
            None => {
                rest = after;
                break;
            }
        }
    }
    out.push_str(rest);
    out
}

/// One line's inline code spans (`` `…` ``, ``` `` … `` ```) to `code`, the rest to `prose`.
fn split_inline_code(line: &str, prose: &mut String, code: &mut String) {
    let mut rest = line;
    while let Some(start) = rest.find('`') {
        let ticks = rest[start..].chars().take_while(|&c| c == '`').count();
        let delim = &rest[start..start + ticks];
        let after = &rest[start + ticks..];
        match after.find(delim) {
            Some(end) => {
                prose.push_str(&rest[..start]);
                code.push_str(&after[..end]);
                code.push(' ');
                rest = &after[end + ticks..];
            }
            None => break,
        }
    }
    prose.push_str(rest);
}

/// Link targets of markdown prose: inline links and images `[t](target "title")`, reference
/// definitions `[label]: target`, and HTML `src="…"`/`href="…"`.
fn link_targets(prose: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line in prose.lines() {
        let mut rest = line;
        while let Some(i) = rest.find("](") {
            let after = &rest[i + 2..];
            let Some(end) = closing_paren(after) else {
                break;
            };
            out.push(clean_target(&after[..end]));
            rest = &after[end..];
        }
        let t = line.trim_start();
        if t.starts_with('[') {
            if let Some(i) = t.find("]:") {
                out.push(clean_target(&t[i + 2..]));
            }
        }
        for attr in ["src=\"", "href=\""] {
            let mut rest = line;
            while let Some(i) = rest.find(attr) {
                let after = &rest[i + attr.len()..];
                let end = after.find('"').unwrap_or(after.len());
                out.push(after[..end].to_string());
                rest = &after[end..];
            }
        }
    }
    out.retain(|t| !t.is_empty());
    out
}

/// Index of the `)` that closes a link target (targets may hold balanced parentheses).
fn closing_paren(s: &str) -> Option<usize> {
    let mut depth = 0usize;
    for (i, c) in s.char_indices() {
        match c {
            '(' => depth += 1,
            ')' if depth == 0 => return Some(i),
            ')' => depth -= 1,
            _ => {}
        }
    }
    None
}

/// A target without its `<…>` brackets and optional title.
fn clean_target(raw: &str) -> String {
    let t = raw.trim();
    if let Some(inner) = t.strip_prefix('<') {
        return inner.split('>').next().unwrap_or("").to_string();
    }
    t.split_whitespace().next().unwrap_or("").to_string()
}

fn is_external(target: &str) -> bool {
    let scheme = target.split(':').next().unwrap_or("");
    target.contains(':')
        && !scheme.is_empty()
        && scheme
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "+-.".contains(c))
}

/// GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens.
fn slug(heading: &str) -> String {
    let mut text = String::new();
    let mut rest = heading;
    // A link in a heading keeps its text only.
    while let Some(i) = rest.find("](") {
        text.push_str(&rest[..i]);
        let after = &rest[i + 2..];
        rest = closing_paren(after).map_or("", |e| &after[e + 1..]);
    }
    text.push_str(rest);
    text.trim()
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || *c == ' ' || *c == '-' || *c == '_')
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

/// The anchors of a markdown file's ATX headings (`#` … `######`), with GitHub's `-1`, `-2`
/// suffixes for repeated headings.
fn anchors(md: &str) -> BTreeSet<String> {
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut out = BTreeSet::new();
    for (line, fenced) in md.lines().zip(fenced_lines(md)) {
        let t = line.trim_start();
        if fenced {
            continue;
        }
        let hashes = t.chars().take_while(|&c| c == '#').count();
        if (1..=6).contains(&hashes) && t[hashes..].starts_with([' ', '\t']) {
            let text = t[hashes..].trim().trim_end_matches('#');
            let base = slug(text);
            let n = seen.entry(base.clone()).or_insert(0);
            out.insert(if *n == 0 {
                base.clone()
            } else {
                format!("{base}-{n}")
            });
            *n += 1;
        }
    }
    out
}

/// `a/./b/../c` → `a/c`; `None` when the path climbs out of its start.
fn normalize(p: &Path) -> Option<PathBuf> {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    return None;
                }
            }
            Component::Normal(s) => out.push(s),
            _ => return None,
        }
    }
    Some(out)
}

/// Problems with the relative links of one markdown file (`file` relative to `root`).
fn check_links(root: &Path, file: &Path, md: &str) -> Vec<String> {
    let (prose, _) = split_code(md);
    let dir = file.parent().unwrap_or(Path::new(""));
    let mut problems = Vec::new();
    for target in link_targets(&prose) {
        if is_external(&target) {
            continue;
        }
        let (path, anchor) = match target.split_once('#') {
            Some((p, a)) => (p, Some(a)),
            None => (target.as_str(), None),
        };
        let rel = if path.is_empty() {
            Some(file.to_path_buf())
        } else {
            normalize(&dir.join(path))
        };
        let Some(rel) = rel.filter(|r| root.join(r).exists()) else {
            problems.push(format!(
                "{}: link `{target}` does not resolve",
                file.display()
            ));
            continue;
        };
        let Some(anchor) = anchor else { continue };
        if rel.extension().is_some_and(|e| e == "md") {
            let text = fs::read_to_string(root.join(&rel)).unwrap_or_default();
            if !anchors(&text).contains(anchor) {
                problems.push(format!(
                    "{}: link `{target}`: no heading `#{anchor}` in {}",
                    file.display(),
                    rel.display()
                ));
            }
        }
    }
    problems
}

/// The top-level folders of the repository whose names mark a path mention.
fn top_dirs(root: &Path) -> BTreeSet<String> {
    fs::read_dir(root)
        .map(|rd| {
            rd.flatten()
                .filter(|e| e.path().is_dir())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n != ".git" && !GENERATED.contains(&n.as_str()))
                .collect()
        })
        .unwrap_or_default()
}

/// Repository paths named in `text`: tokens of path characters holding a `/`, whose first
/// component is a top-level folder or whose last ends in a source extension.
fn path_mentions(text: &str, top: &BTreeSet<String>) -> Vec<String> {
    let is_path_char = |c: char| c.is_ascii_alphanumeric() || "_.-/*{}".contains(c);
    let mut out = Vec::new();
    for raw in text.split(|c: char| !is_path_char(c)) {
        let token = raw.trim_end_matches(['.', '-']);
        let token = token.strip_prefix("./").unwrap_or(token);
        if !token.contains('/') || token.starts_with('/') || token.contains("//") {
            continue;
        }
        let first = token.split('/').next().unwrap_or("");
        if GENERATED.contains(&first) {
            continue;
        }
        let last = token.rsplit('/').next().unwrap_or("");
        let ext = last.rsplit_once('.').map_or("", |(_, e)| e);
        if top.contains(first) || SOURCE_EXT.contains(&ext) {
            out.push(token.to_string());
        }
    }
    out
}

/// Whether a mentioned path exists, from the mentioning file's folder or any folder above it
/// (`kkt/cg.rs` in `src/ggplc/mod.rs`, `src/lib.rs` anywhere). A
/// component with `*` or `{` stands for any name, and so does a file named `x` (`configs/x.toml`
/// in an example of an error message): only the folder before it must exist.
fn mention_resolves(root: &Path, dir: &Path, token: &str) -> bool {
    let is_placeholder = |c: &str| c.contains(['*', '{', '}']) || c == "x" || c.starts_with("x.");
    let fixed: Vec<&str> = token
        .split('/')
        .take_while(|c| !is_placeholder(c))
        .collect();
    let fixed = Path::new(&fixed.join("/")).to_path_buf();
    dir.ancestors()
        .any(|base| normalize(&base.join(&fixed)).is_some_and(|p| root.join(p).exists()))
}

/// The comments of a source, config or script file, one per line (other lines empty).
fn comments(file: &Path, text: &str) -> String {
    let ext = file.extension().and_then(|x| x.to_str()).unwrap_or("");
    let marker = match ext {
        "rs" => "//",
        "toml" | "sh" | "py" | "yml" | "txt" | "" => "#",
        _ => return text.to_string(),
    };
    text.lines()
        .map(|l| l.find(marker).map_or("", |i| &l[i..]))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Problems with the path mentions of one file.
fn check_mentions(root: &Path, file: &Path, text: &str, top: &BTreeSet<String>) -> Vec<String> {
    let dir = file.parent().unwrap_or(Path::new(""));
    let mut problems = Vec::new();
    for (k, line) in text.lines().enumerate() {
        for token in path_mentions(line, top) {
            if !mention_resolves(root, dir, &token) {
                problems.push(format!(
                    "{}:{}: `{token}` is not in the repository",
                    file.display(),
                    k + 1
                ));
            }
        }
    }
    problems
}

/// Every problem of the repository at `root`.
fn check_repo(root: &Path) -> Vec<String> {
    let files = text_files(root);
    let top = top_dirs(root);
    let docs = user_docs(&files);
    let me = Path::new(file!());
    let mut problems = Vec::new();
    for file in &files {
        let Ok(text) = fs::read_to_string(root.join(file)) else {
            continue;
        };
        if docs.contains(file) {
            problems.extend(check_links(root, file, &text));
            let (prose, code) = split_code(&text);
            problems.extend(check_mentions(
                root,
                file,
                &without_link_targets(&prose),
                &top,
            ));
            problems.extend(check_mentions(root, file, &code, &top));
        } else if file.as_path() != me {
            problems.extend(check_mentions(root, file, &comments(file, &text), &top));
        }
        if file.as_path() == me {
            continue;
        }
        if FORBIDDEN.iter().any(|f| text.contains(f)) {
            problems.push(format!(
                "{}: mentions one of {FORBIDDEN:?}, which the repository's users do not have",
                file.display()
            ));
        }
    }
    problems
}

#[test]
fn every_reference_resolves() {
    let problems = check_repo(&repo_root());
    assert!(
        problems.is_empty(),
        "{} broken references:\n{}",
        problems.len(),
        problems.join("\n")
    );
}

// The checker must be able to fail: each rule on a small repository of its own.

fn scratch_repo(name: &str, files: &[(&str, &str)]) -> PathBuf {
    let root = std::env::temp_dir().join(format!("doc_links-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&root);
    for (path, text) in files {
        let p = root.join(path);
        fs::create_dir_all(p.parent().unwrap()).unwrap();
        fs::write(p, text).unwrap();
    }
    root
}

#[test]
fn broken_links_and_anchors_are_found() {
    let root = scratch_repo(
        "links",
        &[
            (
                "README.md",
                "# Top\nSee [design](docs/design.md#the-law), [gone](docs/gone.md), \
                 [bad anchor](docs/design.md#nowhere), [web](https://example.org/x) and \
                 [here](#top).\n![fig](docs/fig.png)\n",
            ),
            (
                "docs/design.md",
                "# Design\n## The law\n```\n# not a heading\n```\n[up](../README.md#top) \
                 [out](../../elsewhere.md)\n",
            ),
        ],
    );
    let problems = check_repo(&root);
    let expect = [
        "README.md: link `docs/gone.md` does not resolve",
        "README.md: link `docs/design.md#nowhere`: no heading `#nowhere` in docs/design.md",
        "README.md: link `docs/fig.png` does not resolve",
        "docs/design.md: link `../../elsewhere.md` does not resolve",
    ];
    assert_eq!(problems, expect, "{problems:#?}");
    let _ = fs::remove_dir_all(root);
}

#[test]
fn missing_paths_and_forbidden_mentions_are_found() {
    let root = scratch_repo(
        "paths",
        &[
            (
                "README.md",
                "Run `configs/a.toml` or configs/missing.toml; outputs in `runs/x/summary.json`; \
                 every `configs/*.toml`, `tests/{name}.rs`, `configs/x.toml`; m/s and x/y/z are units.\n\
                 ```sh\n./target/release/tool --config configs/b.toml\n```\n",
            ),
            (
                "configs/a.toml",
                "# see src/lib.rs and src/gone.rs\nkey = \"src/gone.rs\"\n",
            ),
            (
                "src/lib.rs",
                "//! Follows DESIGN.md §2.\nfn f() {} // see ../shared/x\n",
            ),
            ("src/sub/mod.rs", "// see sub/mod.rs and sub/gone.rs\n"),
            ("tests/t.rs", "// nothing\n"),
        ],
    );
    let problems = check_repo(&root);
    let expect = [
        "README.md:1: `configs/missing.toml` is not in the repository",
        "README.md:3: `configs/b.toml` is not in the repository",
        "configs/a.toml:1: `src/gone.rs` is not in the repository",
        "src/lib.rs: mentions one of [\"DESIGN.md\", \"../shared\"], which the repository's \
         users do not have",
        "src/sub/mod.rs:1: `sub/gone.rs` is not in the repository",
    ];
    assert_eq!(problems, expect, "{problems:#?}");
    let _ = fs::remove_dir_all(root);
}

#[test]
fn slugs_follow_github() {
    assert_eq!(
        slug("The law: eq. 12, regularized"),
        "the-law-eq-12-regularized"
    );
    assert_eq!(slug("`[sim] record_hz` (new)"), "sim-record_hz-new");
    assert_eq!(slug("See [the docs](docs/x.md)"), "see-the-docs");
    let a = anchors("# A\n## A\n### A b\n");
    assert_eq!(a.into_iter().collect::<Vec<_>>(), ["a", "a-1", "a-b"]);
}
