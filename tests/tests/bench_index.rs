//! The index in the top-level BENCHMARKS.md agrees with the pages it
//! summarises.
//!
//! Convention (BENCHMARKS.md says it too): the index is the first table
//! whose header has a `page` and a `headline numbers` column. Its `page`
//! cell links to a page (`crate/BENCHMARKS.md`) or to a section of
//! BENCHMARKS.md itself (`#anchor`); each number in its `headline numbers`
//! cell is quoted verbatim in backticks (`` `7.74 mm` ``). Every such
//! token must appear, with the same characters and not inside a longer
//! number, in a row of a current table of the linked page (or section): a
//! table whose header has the columns number, command, machine, date and
//! commit. So a number changed in a page's current table and not in the
//! index fails here, naming the index cell and the page; so does a linked
//! page or section without a current table.

use std::path::{Path, PathBuf};

/// The benchmark pages the index must cover.
const PAGES: [&str; 5] = [
    "rtde/BENCHMARKS.md",
    "controller/BENCHMARKS.md",
    "hil-sim/BENCHMARKS.md",
    "learner/BENCHMARKS.md",
    "learner/RL_BENCHMARKS.md",
];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn read(rel: &str) -> String {
    let p = root().join(rel);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The cells of a table row (`| a | b |`), trimmed; `None` for other lines.
/// A `|` inside backticks does not split a cell.
fn cells(line: &str) -> Option<Vec<String>> {
    let l = line.trim();
    let inner = l.strip_prefix('|')?.strip_suffix('|')?;
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut code = false;
    for c in inner.chars() {
        match c {
            '`' => {
                code = !code;
                cur.push(c);
            }
            '|' if !code => out.push(std::mem::take(&mut cur).trim().to_string()),
            _ => cur.push(c),
        }
    }
    out.push(cur.trim().to_string());
    Some(out)
}

fn is_separator(row: &[String]) -> bool {
    row.iter()
        .all(|c| !c.is_empty() && c.chars().all(|ch| ch == '-' || ch == ':'))
}

/// GitHub's anchor for a heading: lower case, punctuation dropped, spaces
/// as hyphens.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// The lines of the section headed by `anchor`, up to the next heading of
/// the same or a higher level.
fn section(text: &str, anchor: &str) -> Option<String> {
    let lines: Vec<&str> = text.lines().collect();
    let (start, level) = lines.iter().enumerate().find_map(|(i, l)| {
        let level = l.chars().take_while(|&c| c == '#').count();
        (level > 0 && slug(&l[level..]) == anchor).then_some((i, level))
    })?;
    let end = lines[start + 1..]
        .iter()
        .position(|l| {
            let n = l.chars().take_while(|&c| c == '#').count();
            n > 0 && n <= level
        })
        .map_or(lines.len(), |p| start + 1 + p);
    Some(lines[start..end].join("\n"))
}

/// The backtick-quoted tokens of a cell.
fn quoted(cell: &str) -> Vec<&str> {
    cell.split('`').skip(1).step_by(2).collect()
}

/// `token` occurs in `line` and is not part of a longer number or word.
fn occurs(line: &str, token: &str) -> bool {
    let digit = |c: char| c.is_ascii_digit();
    line.match_indices(token).any(|(i, _)| {
        let before = line[..i].chars().next_back();
        let rest = &line[i + token.len()..];
        let mut after = rest.chars();
        let (next, then) = (after.next(), after.next());
        let joined_before =
            token.starts_with(digit) && before.is_some_and(|c| c.is_alphanumeric() || c == '.');
        let joined_after = token.ends_with(|c: char| c.is_alphanumeric())
            && next.is_some_and(|c| c.is_alphanumeric());
        let longer_number = token.ends_with(digit) && next == Some('.') && then.is_some_and(digit);
        !(joined_before || joined_after || longer_number)
    })
}

/// The header `cells` name a current table: number, command, machine,
/// date and commit (a column may add a qualifier: `date (UTC), load`).
fn is_current_header(head: &[String]) -> bool {
    ["number", "command", "machine", "date", "commit"]
        .iter()
        .all(|want| {
            head.iter()
                .map(|c| c.to_lowercase())
                .any(|h| h == *want || h.starts_with(&format!("{want} ")))
        })
}

/// The body rows of the current tables in a text.
fn current_rows(text: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut in_current = None;
    for l in text.lines() {
        match (cells(l), in_current) {
            (None, _) => in_current = None,
            (Some(head), None) => in_current = Some(is_current_header(&head)),
            (Some(row), Some(true)) if !is_separator(&row) => out.push(l),
            _ => {}
        }
    }
    out
}

struct Entry {
    line: usize,
    page_cell: String,
    target: String,
    headline: String,
}

/// The index rows of BENCHMARKS.md.
fn index(text: &str) -> Vec<Entry> {
    let lines: Vec<&str> = text.lines().collect();
    let (head, page_col, num_col) = lines
        .iter()
        .enumerate()
        .find_map(|(i, l)| {
            let c = cells(l)?;
            let p = c.iter().position(|h| h == "page")?;
            let n = c.iter().position(|h| h == "headline numbers")?;
            Some((i, p, n))
        })
        .expect("BENCHMARKS.md: no index table (a header with `page` and `headline numbers`)");
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate().skip(head + 1) {
        let Some(row) = cells(l) else { break };
        if is_separator(&row) {
            continue;
        }
        let page_cell = row.get(page_col).cloned().unwrap_or_default();
        let target = page_cell
            .split("](")
            .nth(1)
            .and_then(|t| t.split(')').next())
            .unwrap_or_else(|| {
                panic!(
                    "BENCHMARKS.md:{}: the page cell `{page_cell}` has no link",
                    i + 1
                )
            })
            .to_string();
        out.push(Entry {
            line: i + 1,
            page_cell,
            target,
            headline: row.get(num_col).cloned().unwrap_or_default(),
        });
    }
    out
}

#[test]
fn index_numbers_appear_in_their_pages() {
    let top = read("BENCHMARKS.md");
    let entries = index(&top);
    assert!(!entries.is_empty(), "BENCHMARKS.md: the index has no rows");
    let mut problems = Vec::new();
    for e in &entries {
        let (file, anchor) = match e.target.split_once('#') {
            Some((f, a)) => (if f.is_empty() { "BENCHMARKS.md" } else { f }, Some(a)),
            None => (e.target.as_str(), None),
        };
        let page = read(file);
        let text = match anchor {
            Some(a) => section(&page, a).unwrap_or_else(|| {
                panic!("BENCHMARKS.md:{}: {} has no section `#{a}`", e.line, file)
            }),
            None => page,
        };
        let where_ = format!(
            "{file}{}",
            anchor.map(|a| format!("#{a}")).unwrap_or_default()
        );
        let rows = current_rows(&text);
        if rows.is_empty() {
            problems.push(format!(
                "{where_}: no current table (a header with number, command, machine, date, commit)"
            ));
        }
        let tokens = quoted(&e.headline);
        if tokens.is_empty() {
            problems.push(format!(
                "BENCHMARKS.md:{}: the index row for {} quotes no number in backticks",
                e.line, e.page_cell
            ));
        }
        for t in tokens {
            if !rows.iter().any(|r| occurs(r, t)) {
                problems.push(format!(
                    "BENCHMARKS.md:{}: index cell `{t}` (row {}) is not in a current table of {where_}: stale?",
                    e.line, e.page_cell
                ));
            }
        }
    }
    for p in PAGES {
        if !entries
            .iter()
            .any(|e| e.target.split('#').next() == Some(p))
        {
            problems.push(format!("BENCHMARKS.md: the index has no row for {p}"));
        }
    }
    assert!(problems.is_empty(), "\n{}", problems.join("\n"));
}

#[test]
fn occurs_respects_number_boundaries() {
    assert!(occurs("| a | 7.74 mm |", "7.74 mm"));
    assert!(occurs("| a | **7.74 mm** |", "7.74 mm"));
    assert!(!occurs("| a | 17.74 mm |", "7.74 mm"));
    assert!(!occurs("| a | 0.5/5 |", "5/5"));
    assert!(!occurs("| a | 1.91 ms |", "1.9"));
    assert!(occurs("| a | 1.9, 2 |", "1.9"));
    assert!(!occurs("| a | 10/10 |", "0/10"));
    assert!(occurs("| x | 1.89× |", "1.89×"));
}

#[test]
fn slugs_match_github() {
    assert_eq!(
        slug(" The main job: unattended runs (issue 28)"),
        "the-main-job-unattended-runs-issue-28"
    );
    assert_eq!(slug(" Build"), "build");
}
