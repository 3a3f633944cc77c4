//! The README's table of contents lists every section and sub-section, in order, with the
//! anchor GitHub gives the heading: a section added without its entry, or renamed, fails
//! here (issue 17: a README a newcomer can find their way in).

use std::path::Path;

/// GitHub's heading anchor: lower case, punctuation but `-` and `_` dropped, spaces to `-`.
fn anchor(title: &str) -> String {
    title
        .trim()
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || matches!(c, '-' | '_' | ' '))
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

/// `(level, title)` of the `##` and `###` headings outside code blocks.
fn headings(text: &str) -> Vec<(usize, String)> {
    let mut inside = false;
    let mut out = Vec::new();
    for l in text.lines() {
        if l.starts_with("```") {
            inside = !inside;
            continue;
        }
        if inside {
            continue;
        }
        if let Some(t) = l.strip_prefix("### ") {
            out.push((3, t.to_string()));
        } else if let Some(t) = l.strip_prefix("## ") {
            out.push((2, t.to_string()));
        }
    }
    out
}

#[test]
fn the_contents_list_every_section_in_order() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../README.md");
    let text = std::fs::read_to_string(&path).unwrap();
    let start = text.find("## Contents\n").expect("a Contents section");
    let rest = &text[start + "## Contents\n".len()..];
    let end = rest.find("\n## ").expect("a section after the contents");
    let entries: Vec<(usize, String, String)> = rest[..end]
        .lines()
        .filter_map(|l| {
            let level = if l.starts_with("  - [") {
                3
            } else if l.starts_with("- [") {
                2
            } else {
                return None;
            };
            let l = l.trim_start().strip_prefix("- [")?;
            let (title, link) = l.split_once("](#")?;
            Some((
                level,
                title.to_string(),
                link.strip_suffix(')')?.to_string(),
            ))
        })
        .collect();
    let heads: Vec<(usize, String)> = headings(&rest[end..]);
    assert_eq!(
        entries.len(),
        heads.len(),
        "contents {entries:?}\nheadings {heads:?}"
    );
    for ((lv, title, link), (hl, ht)) in entries.iter().zip(&heads) {
        assert_eq!(
            (lv, title),
            (hl, ht),
            "the contents out of step with the headings"
        );
        assert_eq!(link, &anchor(ht), "the anchor of {ht:?}");
    }
}
