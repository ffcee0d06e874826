//! A picture of a reconstruction for the operator: raw grid, estimate and outline side by
//! side, encoded as PNG bytes in memory.

use crate::Reconstruction;
use crate::grid::Grid;
use crate::metrics::polygons;

const GAP: usize = 6;
const TARGET_PX: usize = 240;

struct Canvas {
    w: usize,
    h: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        if x < self.w && y < self.h {
            let k = 3 * (y * self.w + x);
            self.rgb[k..k + 3].copy_from_slice(&c);
        }
    }
}

/// Colour of `t` in 0..1 on a dark-blue to yellow ramp.
fn ramp(t: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 5] = [
        [13.0, 8.0, 135.0],
        [126.0, 3.0, 168.0],
        [204.0, 71.0, 120.0],
        [248.0, 149.0, 64.0],
        [240.0, 249.0, 33.0],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (STOPS.len() - 1) as f64;
    let k = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - k as f64;
    let mut c = [0u8; 3];
    for (ch, out) in c.iter_mut().enumerate() {
        *out = (STOPS[k][ch] * (1.0 - f) + STOPS[k + 1][ch] * f).round() as u8;
    }
    c
}

/// Pixel geometry of one panel: the raw grid's cells, `scale` pixels each.
#[derive(Clone, Copy)]
struct Frame {
    x0_m: f64,
    y_top_m: f64,
    m_per_px: f64,
}

impl Frame {
    fn of(g: &Grid, scale: usize) -> Self {
        Self {
            x0_m: g.x0_m - 0.5 * g.cell_m,
            y_top_m: g.y0_m + (g.ny as f64 - 0.5) * g.cell_m,
            m_per_px: g.cell_m / scale as f64,
        }
    }

    /// Centre of pixel (px, py) of the panel (image rows run downwards, y upwards).
    fn point(&self, px: usize, py: usize) -> (f64, f64) {
        (
            self.x0_m + (px as f64 + 0.5) * self.m_per_px,
            self.y_top_m - (py as f64 + 0.5) * self.m_per_px,
        )
    }
}

/// Index of the cell of `grid` nearest to (x, y), if the point lies on the grid.
fn cell_at(grid: &Grid, x: f64, y: f64) -> Option<usize> {
    let i = ((x - grid.x0_m) / grid.cell_m).round();
    let j = ((y - grid.y0_m) / grid.cell_m).round();
    let inside = i >= 0.0 && j >= 0.0 && i < grid.nx as f64 && j < grid.ny as f64;
    inside.then(|| grid.index(i as usize, j as usize))
}

/// Draws `grid` into the panel at `ox` (panel size `pw` x `ph`); points off the grid
/// show as a zero value on a supported cell.
fn draw_grid(
    canvas: &mut Canvas,
    frame: Frame,
    (ox, pw, ph): (usize, usize, usize),
    grid: &Grid,
    colour: impl Fn(f64, bool) -> [u8; 3],
) {
    let lo = grid
        .values
        .iter()
        .zip(&grid.support)
        .filter(|(_, s)| **s)
        .map(|(v, _)| *v)
        .fold(f64::INFINITY, f64::min)
        .min(0.0);
    let hi = grid.max_supported();
    let span = if hi > lo { hi - lo } else { 1.0 };
    for py in 0..ph {
        for px in 0..pw {
            let (x, y) = frame.point(px, py);
            let (v, s) =
                cell_at(grid, x, y).map_or((0.0, true), |k| (grid.values[k], grid.support[k]));
            canvas.put(ox + px, py, colour((v - lo) / span, s));
        }
    }
}

/// PNG: raw grid | estimate | raw grid in grey with the outline in red and mask tinted.
pub fn render_png(r: &Reconstruction) -> Vec<u8> {
    let g = &r.raw_grid;
    let scale = (TARGET_PX / g.nx.max(g.ny).max(1)).max(1);
    let (pw, ph) = (g.nx * scale, g.ny * scale);
    let frame = Frame::of(g, scale);
    let mut canvas = Canvas {
        w: 3 * pw + 2 * GAP,
        h: ph,
        rgb: vec![255; (3 * pw + 2 * GAP) * ph * 3],
    };
    let heat = |t: f64, s: bool| if s { ramp(t) } else { [60, 60, 60] };
    draw_grid(&mut canvas, frame, (0, pw, ph), g, heat);
    draw_grid(&mut canvas, frame, (pw + GAP, pw, ph), &r.estimate, heat);
    let ox = 2 * (pw + GAP);
    let grey = |t: f64, s: bool| {
        let v = if s {
            (40.0 + 180.0 * t.clamp(0.0, 1.0)) as u8
        } else {
            20
        };
        [v, v, v]
    };
    draw_grid(&mut canvas, frame, (ox, pw, ph), g, grey);
    for py in 0..ph {
        for px in 0..pw {
            let (x, y) = frame.point(px, py);
            let metal = cell_at(&r.estimate, x, y)
                .and_then(|k| r.mask.get(k).copied())
                .unwrap_or(false);
            if metal {
                let k = 3 * (py * canvas.w + ox + px);
                canvas.rgb[k + 2] = canvas.rgb[k + 2].saturating_add(70);
            }
        }
    }
    let to_px = |p: [f64; 2]| -> (f64, f64) {
        (
            ox as f64 + (p[0] - frame.x0_m) / frame.m_per_px,
            (frame.y_top_m - p[1]) / frame.m_per_px,
        )
    };
    for poly in polygons(&r.shape) {
        for ring in poly {
            for seg in ring.windows(2) {
                let (a, b) = (to_px(seg[0]), to_px(seg[1]));
                let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
                for s in 0..=steps {
                    let t = s as f64 / steps as f64;
                    let (x, y) = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
                    if x >= ox as f64 && y >= 0.0 {
                        canvas.put(x as usize, y as usize, [255, 30, 30]);
                    }
                }
            }
        }
    }
    encode(&canvas)
}

fn encode(c: &Canvas) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, c.w as u32, c.h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        // Writing to a Vec cannot fail for a well-formed header; an empty Vec signals a bug.
        let written = enc
            .write_header()
            .and_then(|mut w| w.write_image_data(&c.rgb));
        if written.is_err() {
            return Vec::new();
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_ends() {
        assert_eq!(ramp(0.0), [13, 8, 135]);
        assert_eq!(ramp(1.0), [240, 249, 33]);
        assert_eq!(ramp(f64::NAN), [13, 8, 135]);
    }
}
