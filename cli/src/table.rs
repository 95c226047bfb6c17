//! `maca plot table`: the Fig. 5 tables of a reproduction as one PNG (`fig5.png`), the same
//! cells as `report.md` (median [min, max] over seeds, the paper's value in parentheses).

use std::path::Path;

use anyhow::{Context, Result, bail};
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::style::FONT;

/// One table: its title, the column heads and the rows (the first cell of each names it).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Grid {
    /// The measure.
    pub(crate) title: String,
    /// `method`, then one column per scenario.
    pub(crate) header: Vec<String>,
    /// One row per method that was run.
    pub(crate) rows: Vec<Vec<String>>,
}

impl Grid {
    /// The markdown of the table (a `## title`, the header, the rows, a blank line).
    pub(crate) fn markdown(&self) -> String {
        let line = |cells: &[String]| format!("| {} |\n", cells.join(" | "));
        let mut md = format!("## {}\n\n", self.title);
        md.push_str(&line(&self.header));
        md.push_str(&format!(
            "|---|{}\n",
            "---|".repeat(self.header.len().saturating_sub(1))
        ));
        for r in &self.rows {
            md.push_str(&line(r));
        }
        md.push('\n');
        md
    }
}

const PAD: i32 = 10;
const ROW_H: i32 = 26;
const TITLE_H: i32 = 34;
const GAP: i32 = 18;
const TEXT: u32 = 15;

/// Draws `grids` one below the other into a PNG at `out`, each column as wide as its widest
/// cell; `caption` goes on top.
pub(crate) fn draw(grids: &[Grid], caption: &str, out: &Path) -> Result<()> {
    if grids.is_empty() {
        bail!("no tables to draw");
    }
    crate::style::register_font()?;
    let font = (FONT, TEXT).into_font();
    let bold = (FONT, TEXT + 2).into_font().style(FontStyle::Bold);
    // Text widths need a drawing area: measure on a 1x1 one first.
    let mut probe = vec![0u8; 3];
    let (widths, caption_w): (Vec<Vec<i32>>, i32) = {
        let area = BitMapBackend::with_buffer(&mut probe, (1, 1)).into_drawing_area();
        // The bold face, the wider one, for every cell.
        let style = TextStyle::from(bold.clone());
        let w = |s: &str| {
            area.estimate_text_size(s, &style)
                .map_or(0, |(w, _)| w as i32)
        };
        let widths = grids
            .iter()
            .map(|g| {
                let cols = g.header.len();
                (0..cols)
                    .map(|c| {
                        std::iter::once(&g.header)
                            .chain(&g.rows)
                            .filter_map(|r| r.get(c))
                            .map(|s| w(s))
                            .max()
                            .unwrap_or(0)
                            + 2 * PAD
                    })
                    .collect()
            })
            .collect();
        (widths, w(caption))
    };
    let width = widths
        .iter()
        .map(|w| w.iter().sum::<i32>())
        .max()
        .unwrap_or(0)
        .max(caption_w)
        .max(300)
        + 2 * PAD;
    let height = TITLE_H
        + grids
            .iter()
            .map(|g| TITLE_H + ROW_H * (g.rows.len() as i32 + 1) + GAP)
            .sum::<i32>()
        + PAD;
    let root = BitMapBackend::new(out, (width as u32, height as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    root.draw(&Text::new(caption.to_owned(), (PAD, PAD), bold.clone()))?;
    let mut y = TITLE_H;
    for (g, w) in grids.iter().zip(&widths) {
        y = draw_grid(&root, g, w, y, (&font, &bold))?;
    }
    root.present()
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}

/// One table from `y` down; returns the `y` below it.
fn draw_grid<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    g: &Grid,
    widths: &[i32],
    mut y: i32,
    (font, bold): (&FontDesc<'_>, &FontDesc<'_>),
) -> Result<i32>
where
    DB::ErrorType: 'static,
{
    root.draw(&Text::new(g.title.clone(), (PAD, y + 8), bold.clone()))?;
    y += TITLE_H;
    let total: i32 = widths.iter().sum();
    for (k, row) in std::iter::once(&g.header).chain(&g.rows).enumerate() {
        if k == 0 {
            root.draw(&Rectangle::new(
                [(PAD, y), (PAD + total, y + ROW_H)],
                RGBColor(230, 230, 236).filled(),
            ))?;
        } else if k % 2 == 0 {
            root.draw(&Rectangle::new(
                [(PAD, y), (PAD + total, y + ROW_H)],
                RGBColor(246, 246, 248).filled(),
            ))?;
        }
        let mut x = PAD;
        for (c, text) in row.iter().enumerate() {
            let f = if k == 0 || c == 0 { bold } else { font };
            root.draw(&Text::new(text.clone(), (x + PAD, y + 5), f.clone()))?;
            x += widths.get(c).copied().unwrap_or(0);
        }
        y += ROW_H;
    }
    root.draw(&Rectangle::new(
        [
            (PAD, y - ROW_H * (g.rows.len() as i32 + 1)),
            (PAD + total, y),
        ],
        BLACK.stroke_width(1),
    ))?;
    Ok(y + GAP)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::{Grid, draw};

    fn grid() -> Grid {
        Grid {
            title: "Failure rate %".to_owned(),
            header: vec!["method".to_owned(), "2u1o".to_owned(), "3u1o".to_owned()],
            rows: vec![
                vec!["E2Coop".to_owned(), "0 (0)".to_owned(), "1 (0)".to_owned()],
                vec![
                    "MACA (EAS)".to_owned(),
                    "0 [0, 1] (0)".to_owned(),
                    "2 [1, 4] (0)".to_owned(),
                ],
            ],
        }
    }

    /// The markdown form, by hand.
    #[test]
    fn markdown_by_hand() {
        assert_eq!(
            grid().markdown(),
            "## Failure rate %\n\n| method | 2u1o | 3u1o |\n|---|---|---|\n| E2Coop | 0 (0) | 1 (0) |\n\
             | MACA (EAS) | 0 [0, 1] (0) | 2 [1, 4] (0) |\n\n"
        );
    }

    /// A PNG as tall as its rows, and no table is an error.
    #[test]
    fn draws_a_png_sized_by_its_tables() {
        if crate::style::register_font().is_err() {
            eprintln!("no font here: skipped");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("t.png");
        draw(&[grid(), grid()], "caption", &out).unwrap();
        let bytes = std::fs::read(&out).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        // The PNG header's height field: the caption, two titles, six rows, two gaps.
        let h = u32::from_be_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]);
        assert_eq!(h as i32, 34 + 2 * (34 + 26 * 3 + 18) + 10);
        assert!(draw(&[], "x", &out).is_err());
    }
}
