//! `maca plot trajectory --gif` (and the GIF at the end of `maca train`): an episode as an
//! animated GIF, one frame per trace step, spawn first.
//!
//! Frame k is `maca_render::draw_frame` of `steps[..=k]` over one fixed view (the whole
//! episode's), under a title (scenario, seed, step and time) with metre axes; without a font
//! the frames are drawn bare, with a warning. Frames play at `fps` (GIF delays are whole
//! centiseconds: 100 / fps, rounded), the last one 2 s longer, looping forever.
//!
//! Encoding (the `gif` crate, pure Rust): one global palette of the 255 commonest colours of
//! the last frame (it holds every trail), every other colour mapped to its nearest; index 255
//! is transparent. Every frame after the first stores only the rectangle that changed, with
//! its unchanged pixels transparent over the previous frame, so a frame costs about what moved.

use std::borrow::Cow;
use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use maca_render::View;
use maca_sim::Trace;
use plotters::prelude::*;

use crate::style::{register_font, titled_chart};

/// Width and height of a GIF when `--size` is not given, in pixels.
pub(crate) const DEFAULT_SIZE: u32 = 480;
/// The largest GIF side `--size` may ask for.
pub(crate) const MAX_SIZE: u32 = 2000;
/// How much longer the last frame stays, in centiseconds.
const HOLD_LAST_CS: u16 = 200;
/// The palette index of "unchanged since the previous frame".
const TRANSPARENT: u8 = 255;

/// What [`write_gif`] wrote.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Written {
    /// Frames (one per trace step).
    pub(crate) frames: usize,
    /// Bytes of the file.
    pub(crate) bytes: u64,
    /// Seconds spent drawing and encoding.
    pub(crate) seconds: f64,
}

/// Writes `trace` as a `size` x `size` animated GIF at `out`, `fps` frames per second.
pub(crate) fn write_gif(trace: &Trace, out: &Path, size: u32, fps: u32) -> Result<Written> {
    if size > MAX_SIZE {
        bail!("a GIF of {size} px per side is too large: --size at most {MAX_SIZE}");
    }
    let started = Instant::now();
    let titled = match register_font() {
        Ok(()) => true,
        Err(e) => {
            eprintln!("warning: {e:#}: the GIF's frames have no title or axes");
            false
        }
    };
    let n = trace.steps.len();
    if n == 0 {
        bail!("the trace has no steps");
    }
    let side = u16::try_from(size).context("GIF size")?;
    let view = maca_render::square_view(&trace.scenario, &trace.steps);
    let mut rgb = vec![255u8; size as usize * size as usize * 3];
    render(&mut rgb, trace, n - 1, view, size, titled)?;
    let mut palette = Palette::of(&rgb);

    let partial = out.with_extension("gif.partial");
    let file = File::create(&partial).with_context(|| format!("creating {}", partial.display()))?;
    let mut enc = gif::Encoder::new(BufWriter::new(file), side, side, &palette.rgb)?;
    enc.set_repeat(gif::Repeat::Infinite)?;
    // 1..=50 fps: 2..=100 centiseconds.
    let delay = (100.0 / f64::from(fps.max(1))).round().max(1.0) as u16;
    let mut prev: Vec<u8> = Vec::new();
    let mut idx = vec![0u8; size as usize * size as usize];
    for k in 0..n {
        render(&mut rgb, trace, k, view, size, titled)?;
        palette.index(&rgb, &mut idx);
        let mut frame = if prev.is_empty() {
            full_frame(&idx, side)
        } else {
            changed_rect(&prev, &idx, side)
        };
        frame.delay = if k + 1 == n {
            delay.saturating_add(HOLD_LAST_CS)
        } else {
            delay
        };
        enc.write_frame(&frame)?;
        std::mem::swap(&mut prev, &mut idx);
        if idx.is_empty() {
            idx = vec![0u8; prev.len()];
        }
    }
    let mut w = enc.into_inner()?;
    w.flush()?;
    drop(w);
    std::fs::rename(&partial, out)
        .with_context(|| format!("renaming {} to {}", partial.display(), out.display()))?;
    Ok(Written {
        frames: n,
        bytes: std::fs::metadata(out)?.len(),
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Draws frame `k` of `trace` into `rgb` (`size` x `size` RGB).
fn render(
    rgb: &mut [u8],
    trace: &Trace,
    k: usize,
    view: View,
    size: u32,
    titled: bool,
) -> Result<()> {
    let steps = trace.steps.get(..=k).context("no such step")?;
    let now = steps.last().context("no such step")?;
    let backend = BitMapBackend::with_buffer_and_format(rgb, (size, size))?;
    let root = backend.into_drawing_area();
    root.fill(&WHITE)?;
    let sc = &trace.scenario;
    if titled {
        let title = format!(
            "{} seed {}: t = {:.0} s (step {}/{})",
            sc.name,
            trace.seed,
            f64::from(now.t) * trace.dt,
            now.t,
            trace.steps.len() - 1
        );
        let mut chart = titled_chart(&root, title, view, size)?;
        maca_render::draw_frame(&mut chart, sc, steps)?;
    } else {
        let mut chart = maca_render::bare_chart(&root, view)?;
        maca_render::draw_frame(&mut chart, sc, steps)?;
    }
    root.present()?;
    Ok(())
}

/// One global palette and the colour-to-index map that goes with it.
#[derive(Debug)]
struct Palette {
    /// 256 colours as r, g, b bytes (255 is [`TRANSPARENT`]'s).
    rgb: Vec<u8>,
    /// Every colour seen so far and its index.
    index_of: HashMap<[u8; 3], u8>,
}

impl Palette {
    /// The 255 commonest colours of the frame `rgb` (ties broken by colour, so the same frame
    /// gives the same palette).
    fn of(rgb: &[u8]) -> Self {
        let mut counts: HashMap<[u8; 3], u64> = HashMap::new();
        for p in rgb.chunks_exact(3) {
            *counts.entry([p[0], p[1], p[2]]).or_default() += 1;
        }
        let mut by_count: Vec<([u8; 3], u64)> = counts.into_iter().collect();
        by_count.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        by_count.truncate(usize::from(TRANSPARENT));
        let mut palette = vec![255u8; 256 * 3];
        let mut index_of = HashMap::new();
        for (i, (c, _)) in by_count.iter().enumerate() {
            palette[i * 3..i * 3 + 3].copy_from_slice(c);
            // At most 255 entries: i fits a u8.
            index_of.insert(*c, i as u8);
        }
        Self {
            rgb: palette,
            index_of,
        }
    }

    /// The index of the palette colour nearest to `c` (squared distance; the palette's own
    /// colours map to themselves).
    fn nearest(&mut self, c: [u8; 3]) -> u8 {
        if let Some(&i) = self.index_of.get(&c) {
            return i;
        }
        let d = |p: &[u8]| -> i32 {
            (0..3)
                .map(|j| (i32::from(p[j]) - i32::from(c[j])).pow(2))
                .sum()
        };
        let used = self.index_of.len();
        let best = self
            .rgb
            .chunks_exact(3)
            .take(used)
            .enumerate()
            .min_by_key(|(_, p)| d(p));
        let i = best.map_or(0, |(i, _)| i as u8);
        self.index_of.insert(c, i);
        i
    }

    /// `rgb` as palette indices into `out`.
    fn index(&mut self, rgb: &[u8], out: &mut [u8]) {
        let mut last = ([255u8, 255, 255], self.nearest([255, 255, 255]));
        for (p, o) in rgb.chunks_exact(3).zip(out.iter_mut()) {
            let c = [p[0], p[1], p[2]];
            if c != last.0 {
                last = (c, self.nearest(c));
            }
            *o = last.1;
        }
    }
}

/// The whole picture `idx` as one frame.
fn full_frame(idx: &[u8], side: u16) -> gif::Frame<'static> {
    gif::Frame {
        width: side,
        height: side,
        buffer: Cow::Owned(idx.to_vec()),
        transparent: Some(TRANSPARENT),
        dispose: gif::DisposalMethod::Keep,
        ..gif::Frame::default()
    }
}

/// The rectangle of `idx` that differs from `prev` (both `side` x `side`), its unchanged
/// pixels transparent; one transparent pixel when nothing changed.
fn changed_rect(prev: &[u8], idx: &[u8], side: u16) -> gif::Frame<'static> {
    let w = usize::from(side);
    let (mut x0, mut y0, mut x1, mut y1) = (w, w, 0, 0);
    for (i, (a, b)) in prev.iter().zip(idx).enumerate() {
        if a != b {
            let (x, y) = (i % w, i / w);
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    let (left, top, width, height, buffer) = if x0 > x1 {
        (0, 0, 1, 1, vec![TRANSPARENT])
    } else {
        let mut buf = Vec::with_capacity((x1 - x0 + 1) * (y1 - y0 + 1));
        for y in y0..=y1 {
            let row = y * w;
            for x in x0..=x1 {
                let (a, b) = (prev[row + x], idx[row + x]);
                buf.push(if a == b { TRANSPARENT } else { b });
            }
        }
        (x0, y0, x1 - x0 + 1, y1 - y0 + 1, buf)
    };
    // Every coordinate is below `side`, a u16.
    gif::Frame {
        left: left as u16,
        top: top as u16,
        width: width as u16,
        height: height as u16,
        buffer: Cow::Owned(buffer),
        transparent: Some(TRANSPARENT),
        dispose: gif::DisposalMethod::Keep,
        ..gif::Frame::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unchanged_frame_is_one_transparent_pixel_and_a_change_its_rectangle() {
        let prev = vec![1u8; 16];
        let same = changed_rect(&prev, &prev, 4);
        assert_eq!((same.width, same.height), (1, 1));
        assert_eq!(&*same.buffer, &[TRANSPARENT]);
        let mut idx = prev.clone();
        idx[4 + 1] = 7; // (1, 1)
        idx[2 * 4 + 2] = 9; // (2, 2)
        let f = changed_rect(&prev, &idx, 4);
        assert_eq!((f.left, f.top, f.width, f.height), (1, 1, 2, 2));
        assert_eq!(&*f.buffer, &[7, TRANSPARENT, TRANSPARENT, 9]);
    }

    #[test]
    fn the_palette_keeps_common_colours_and_maps_others_to_the_nearest() {
        let mut rgb = Vec::new();
        for _ in 0..10 {
            rgb.extend_from_slice(&[255, 255, 255]);
        }
        rgb.extend_from_slice(&[200, 0, 0]);
        let mut p = Palette::of(&rgb);
        assert_eq!(p.nearest([255, 255, 255]), 0);
        assert_eq!(p.nearest([200, 0, 0]), 1);
        assert_eq!(p.nearest([190, 10, 5]), 1);
        let mut idx = vec![0u8; 11];
        p.index(&rgb, &mut idx);
        assert_eq!(idx[10], 1);
        assert!(idx[..10].iter().all(|&i| i == 0));
    }
}
