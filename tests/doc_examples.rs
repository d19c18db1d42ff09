//! Every public item page shows a code example.
//!
//! The scan walks `src/` and looks at each column-0 `pub` item (`struct`, `enum`, `trait`, `fn`,
//! `unsafe fn`, `const`, `type`, `static`, `mod`; not `pub(crate)` or an indented `pub` inside an
//! `impl`): its doc block is the run of `///` and `#[...]` lines directly above it, and it passes
//! when that block holds a fenced code block (a line with three backticks). A `pub mod x;` line
//! is checked through the `//!` docs of its file (`x.rs` or `x/mod.rs` beside the declaring file,
//! or under its folder), which are the module's page. The same rules as the maintainers'
//! `doccount` script, so both count the same items.
//!
//! The test fails listing every item without an example, as `path:line kind name`.

use std::fs;
use std::path::{Path, PathBuf};

/// Items allowed to go without an example, as `path-under-src:kind name` with the reason beside
/// each. Empty: every public item so far can show a meaningful assertion. An entry here needs a
/// comment saying why no example can be written for it.
const ALLOWED: &[&str] = &[];

/// Kinds a column-0 `pub` item can have, as they follow `pub `.
const KINDS: &[&str] = &[
    "struct", "enum", "trait", "fn", "const", "type", "static", "mod",
];

/// An item the scan found.
#[derive(Debug, Clone, PartialEq)]
struct Item {
    line: usize,
    kind: String,
    name: String,
    /// `pub mod x;` (its page is another file's `//!` docs).
    mod_decl: bool,
    has_example: bool,
}

/// The kind and name of a column-0 `pub` item line, with whether it is `pub mod x;`.
fn parse_item(line: &str) -> Option<(String, String, bool)> {
    let rest = line.strip_prefix("pub ")?;
    let (kind, rest) = if let Some(r) = rest.strip_prefix("unsafe fn ") {
        ("unsafe fn".to_string(), r)
    } else {
        let kind = KINDS
            .iter()
            .find(|k| rest.strip_prefix(**k).is_some_and(|r| r.starts_with(' ')))?;
        (kind.to_string(), &rest[kind.len()..])
    };
    let rest = rest.trim_start_matches(' ');
    let name: String = rest
        .chars()
        .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
        .collect();
    if name.is_empty() {
        return None;
    }
    let mod_decl = kind == "mod" && line.trim_end().ends_with(';');
    Some((kind, name, mod_decl))
}

fn is_fence(line: &str) -> bool {
    line.contains("```")
}

/// Scans one source file. `module_page(name)` gives the `//!` docs of the file a `pub mod name;`
/// line declares (empty when there is none).
fn scan(source: &str, module_page: &dyn Fn(&str) -> String) -> Vec<Item> {
    let lines: Vec<&str> = source.split('\n').collect();
    let mut items = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let Some((kind, name, mod_decl)) = parse_item(line) else {
            continue;
        };
        let has_example = if mod_decl {
            module_page(&name)
                .lines()
                .any(|l| l.starts_with("//!") && is_fence(l))
        } else {
            lines[..i]
                .iter()
                .rev()
                .map(|l| l.trim())
                .take_while(|l| l.starts_with("///") || l.starts_with("#["))
                .any(is_fence)
        };
        items.push(Item {
            line: i + 1,
            kind,
            name,
            mod_decl,
            has_example,
        });
    }
    items
}

/// The text of the file `pub mod name;` in `file` declares, or empty.
fn module_file_text(file: &Path, name: &str) -> String {
    let dir = file.parent().unwrap();
    let stem = file.file_stem().unwrap().to_str().unwrap();
    let sub = if stem == "lib" || stem == "mod" {
        dir.to_path_buf()
    } else {
        dir.join(stem)
    };
    [
        sub.join(format!("{name}.rs")),
        sub.join(name).join("mod.rs"),
    ]
    .iter()
    .find_map(|p| fs::read_to_string(p).ok())
    .unwrap_or_default()
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for p in entries {
        // as Python's glob, which the maintainers' script uses: hidden entries are skipped
        if p.file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        {
            continue;
        }
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn every_public_item_has_an_example() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    assert!(!files.is_empty(), "no source files under {}", src.display());
    let mut total = 0;
    let mut missing = Vec::new();
    let mut allowed_used = Vec::new();
    for file in &files {
        let text = fs::read_to_string(file).unwrap();
        let rel = file
            .strip_prefix(&src)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        for item in scan(&text, &|name| module_file_text(file, name)) {
            total += 1;
            if item.has_example {
                continue;
            }
            let key = format!("{rel}:{} {}", item.kind, item.name);
            if ALLOWED.contains(&key.as_str()) {
                allowed_used.push(key);
            } else {
                let page = if item.mod_decl {
                    " (module page: its file's //! docs)"
                } else {
                    ""
                };
                missing.push(format!(
                    "src/{rel}:{} {} {}{page}",
                    item.line, item.kind, item.name
                ));
            }
        }
    }
    assert!(
        total > 100,
        "found only {total} public items under src/: is the scan broken?"
    );
    let stale: Vec<_> = ALLOWED
        .iter()
        .filter(|a| !allowed_used.iter().any(|u| u == *a))
        .collect();
    assert!(
        stale.is_empty(),
        "allow-list entries that no longer need it: {stale:?}"
    );
    assert!(
        missing.is_empty(),
        "{} of {total} public items have no code example in their docs:\n{}",
        missing.len(),
        missing.join("\n")
    );
}

#[test]
fn scanner_flags_exactly_the_undocumented_items() {
    let source = "\
//! A module.

/// Documented, with an example.
///
/// ```
/// assert_eq!(1 + 1, 2);
/// ```
#[derive(Debug)]
pub struct Shown;

/// Documented in prose only.
#[derive(Debug)]
pub struct Bare;

/// An example above an unrelated gap does not count for the next item.
/// ```
/// assert!(true);
/// ```

pub fn detached() {}

pub(crate) fn hidden() {}

impl Shown {
    pub fn method(&self) {}
}

/// ```
/// let _ = 0;
/// ```
pub unsafe fn risky() {}

pub mod paged;
pub mod blank;
";
    let pages = |name: &str| match name {
        "paged" => {
            "//! A page.\n//!\n//! ```\n//! assert!(1 < 2);\n//! ```\npub fn f() {}\n".to_string()
        }
        // prose only, and a fence outside the //! docs does not count
        "blank" => "//! Prose only.\n/// ```\n/// x\n/// ```\npub fn g() {}\n".to_string(),
        _ => String::new(),
    };
    let items = scan(source, &pages);
    let names: Vec<_> = items
        .iter()
        .map(|i| (i.kind.as_str(), i.name.as_str()))
        .collect();
    assert_eq!(
        names,
        [
            ("struct", "Shown"),
            ("struct", "Bare"),
            ("fn", "detached"),
            ("unsafe fn", "risky"),
            ("mod", "paged"),
            ("mod", "blank")
        ]
    );
    let flagged: Vec<_> = items
        .iter()
        .filter(|i| !i.has_example)
        .map(|i| i.name.as_str())
        .collect();
    assert_eq!(flagged, ["Bare", "detached", "blank"]);
    assert_eq!(items[1].line, 13);
}
