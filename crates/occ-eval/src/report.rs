//! A report folder that a person opens in a browser: `index.html` with sections of text,
//! tables and pictures (paths relative to the folder). Written atomically.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

/// One block of a report.
#[derive(Debug, Clone)]
pub enum Block {
    /// A heading.
    Heading(String),
    /// A paragraph of plain text (escaped).
    Text(String),
    /// Preformatted text (escaped), e.g. a command's output.
    Pre(String),
    /// A table: header row and body rows (cells escaped).
    Table {
        /// Column titles.
        header: Vec<String>,
        /// Rows of cells.
        rows: Vec<Vec<String>>,
    },
    /// A picture (path relative to the report folder) with a caption.
    Image {
        /// Relative path of the picture.
        path: String,
        /// Caption under the picture.
        caption: String,
    },
    /// Another page of the report folder shown inside this one (an interactive viewer), with a
    /// caption and a link to open it on its own.
    Embed {
        /// Relative path of the page.
        path: String,
        /// Caption under it.
        caption: String,
    },
}

/// A report: a title and blocks in order.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// Page title.
    pub title: String,
    /// Content.
    pub blocks: Vec<Block>,
}

/// `s` escaped for HTML text and attribute values.
pub(crate) fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

impl Report {
    /// A new, empty report.
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            blocks: Vec::new(),
        }
    }

    /// Appends a block.
    pub fn push(&mut self, block: Block) -> &mut Self {
        self.blocks.push(block);
        self
    }

    /// The HTML page.
    pub fn to_html(&self) -> String {
        let mut h = String::new();
        let _ = write!(
            h,
            "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>{}</title>\n<style>\
             body{{font-family:sans-serif;background:#111;color:#ddd;margin:2em;max-width:1800px}}\
             table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #444;padding:4px 8px;\
             text-align:right}}th{{background:#222}}img{{max-width:100%;border:1px solid #333}}\
             figure{{margin:1em 0}}iframe{{width:100%;height:720px;border:1px solid #333}}pre{{background:#1b1b1f;padding:1em;overflow:auto}}\
             </style></head><body>\n<h1>{}</h1>\n",
            escape(&self.title),
            escape(&self.title)
        );
        for block in &self.blocks {
            match block {
                Block::Heading(t) => {
                    let _ = writeln!(h, "<h2>{}</h2>", escape(t));
                }
                Block::Text(t) => {
                    let _ = writeln!(h, "<p>{}</p>", escape(t));
                }
                Block::Pre(t) => {
                    let _ = writeln!(h, "<pre>{}</pre>", escape(t));
                }
                Block::Table { header, rows } => {
                    h.push_str("<table><tr>");
                    for c in header {
                        let _ = write!(h, "<th>{}</th>", escape(c));
                    }
                    h.push_str("</tr>\n");
                    for row in rows {
                        h.push_str("<tr>");
                        for c in row {
                            let _ = write!(h, "<td>{}</td>", escape(c));
                        }
                        h.push_str("</tr>\n");
                    }
                    h.push_str("</table>\n");
                }
                Block::Image { path, caption } => {
                    let _ = writeln!(
                        h,
                        "<figure><a href=\"{p}\"><img src=\"{p}\" alt=\"{c}\"></a>\
                         <figcaption>{c}</figcaption></figure>",
                        p = escape(path),
                        c = escape(caption)
                    );
                }
                Block::Embed { path, caption } => {
                    let _ = writeln!(
                        h,
                        "<figure><iframe src=\"{p}\" title=\"{c}\" loading=\"lazy\"></iframe>\
                         <figcaption>{c} (<a href=\"{p}\">open on its own</a>)</figcaption></figure>",
                        p = escape(path),
                        c = escape(caption)
                    );
                }
            }
        }
        h.push_str("</body></html>\n");
        h
    }

    /// Writes `dir/index.html` atomically (temp file + rename).
    ///
    /// # Errors
    /// Any I/O error, with the path in the message.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join("index.html");
        let tmp = dir.join(".index.html.tmp");
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(self.to_html().as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, &path)
            .map_err(|e| std::io::Error::new(e.kind(), format!("{e}: {}", path.display())))
    }
}

/// Blocks for the Markdown this crate writes (metrics.md): each run of `|`-rows becomes a
/// [`Block::Table`] (the first row its header, the `|:--|--:|` rule dropped, `\|` unescaped),
/// every other non-empty line a [`Block::Text`]. Emphasis markers around a whole line or cell
/// (`_x_`) are dropped.
pub fn markdown_blocks(md: &str) -> Vec<Block> {
    fn plain(s: &str) -> String {
        let s = s.trim();
        s.strip_prefix('_')
            .and_then(|t| t.strip_suffix('_'))
            .unwrap_or(s)
            .to_owned()
    }
    fn cells(line: &str) -> Vec<String> {
        let inner = line.trim().trim_start_matches('|');
        let inner = inner.strip_suffix('|').unwrap_or(inner);
        let (mut out, mut cur) = (Vec::new(), String::new());
        let mut chars = inner.chars().peekable();
        while let Some(c) = chars.next() {
            match c {
                '\\' if chars.peek() == Some(&'|') => {
                    chars.next();
                    cur.push('|');
                }
                '|' => out.push(std::mem::take(&mut cur)),
                c => cur.push(c),
            }
        }
        out.push(cur);
        out.iter().map(|c| plain(c)).collect()
    }
    let is_rule = |cs: &[String]| {
        cs.iter()
            .all(|c| !c.is_empty() && c.chars().all(|ch| matches!(ch, ':' | '-')))
    };
    let mut blocks = Vec::new();
    let mut table: Vec<Vec<String>> = Vec::new();
    let flush = |table: &mut Vec<Vec<String>>, blocks: &mut Vec<Block>| {
        if !table.is_empty() {
            let header = table.remove(0);
            blocks.push(Block::Table {
                header,
                rows: std::mem::take(table),
            });
        }
    };
    for line in md.lines() {
        if line.trim_start().starts_with('|') {
            let cs = cells(line);
            if !is_rule(&cs) {
                table.push(cs);
            }
            continue;
        }
        flush(&mut table, &mut blocks);
        if !line.trim().is_empty() {
            blocks.push(Block::Text(plain(line)));
        }
    }
    flush(&mut table, &mut blocks);
    blocks
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_tables_become_table_blocks() {
        let md = "_Official convention_\n\n| Method | mIoU 1s |\n|:--|--:|\n| a\\|b | 1.50 |\n\
                  | _GT voxels (%)_ | _3.2_ |\n\nnext\n";
        let blocks = markdown_blocks(md);
        assert_eq!(blocks.len(), 3, "{blocks:?}");
        assert!(matches!(&blocks[0], Block::Text(t) if t == "Official convention"));
        match &blocks[1] {
            Block::Table { header, rows } => {
                assert_eq!(header, &["Method", "mIoU 1s"]);
                assert_eq!(rows[0], ["a|b", "1.50"]);
                assert_eq!(rows[1], ["GT voxels (%)", "3.2"]);
                assert_eq!(rows.len(), 2);
            }
            b => panic!("not a table: {b:?}"),
        }
        assert!(matches!(&blocks[2], Block::Text(t) if t == "next"));
    }

    #[test]
    fn html_escapes_text_and_lists_every_block() {
        let mut r = Report::new("a <b> & c");
        r.push(Block::Text("x < y".into()));
        r.push(Block::Table {
            header: vec!["h".into()],
            rows: vec![vec!["1".into()]],
        });
        r.push(Block::Image {
            path: "img/a.png".into(),
            caption: "cap".into(),
        });
        r.push(Block::Embed {
            path: "view a.html".into(),
            caption: "3D".into(),
        });
        let html = r.to_html();
        assert!(html.contains("<title>a &lt;b&gt; &amp; c</title>"));
        assert!(html.contains("<p>x &lt; y</p>"));
        assert!(html.contains("<td>1</td>"));
        assert!(html.contains("src=\"img/a.png\""));
        assert!(html.contains("<iframe src=\"view a.html\""));
        assert!(html.contains("<a href=\"view a.html\">open on its own</a>"));
        let dir = tempfile::tempdir().expect("tempdir");
        r.write(dir.path()).expect("write");
        let on_disk = std::fs::read_to_string(dir.path().join("index.html")).expect("read");
        assert_eq!(on_disk, html);
    }
}
