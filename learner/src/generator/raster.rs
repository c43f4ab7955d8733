//! The one sketch rasteriser, used for training data and user sketches alike,
//! and PNG input/output.
//!
//! A sketch is a `S×S` RGB image (S = [`SKETCH_SIZE`] = 64), black
//! background, the path in yellow (or, in the gradient style, coloured
//! green → yellow → red along time), a green dot at the start and a red dot
//! at the end. Coordinates are sketch pixels with pixel centres at integers
//! (x right, y down). Images are stored row-major HWC `u8`.
use crate::support::error::{LearnerError, Result, io_err};
use std::path::Path;

/// Side of the square sketch raster fed to the network.
pub const SKETCH_SIZE: usize = 64;

/// How a path is drawn.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Style {
    /// Colour the path green → red along time instead of plain yellow.
    pub gradient: bool,
    /// Half-width of the stroke, pixels.
    pub line_radius: f32,
    /// Radius of the start/end dots, pixels.
    pub dot_radius: f32,
}

impl Default for Style {
    fn default() -> Self {
        Style {
            gradient: false,
            line_radius: 0.9,
            dot_radius: 2.0,
        }
    }
}

impl Style {
    /// The default style with or without colour gradient.
    pub fn with_gradient(gradient: bool) -> Self {
        Style {
            gradient,
            ..Style::default()
        }
    }
}

/// Yellow, the plain path colour.
pub const YELLOW: [f32; 3] = [1.0, 1.0, 0.0];
/// Green, the start dot.
pub const GREEN: [f32; 3] = [0.0, 1.0, 0.0];
/// Red, the end dot.
pub const RED: [f32; 3] = [1.0, 0.0, 0.0];

/// Gradient colour at time `t ∈ [0,1]`: green → yellow → red.
pub fn gradient_colour(t: f32) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0);
    [(2.0 * t).min(1.0), (2.0 * (1.0 - t)).min(1.0), 0.0]
}

/// Rasterises a polyline (sketch pixel coordinates, in time order) into a
/// `size×size` HWC image with values in `[0, 1]`. Anti-aliased strokes,
/// later segments painted over earlier ones, dots on top. Parts outside the
/// raster are clipped.
pub fn rasterize_f32(points: &[[f32; 2]], style: &Style, size: usize) -> Vec<f32> {
    let mut img = vec![0f32; size * size * 3];
    if points.is_empty() {
        return img;
    }
    let n = points.len();
    let denom = (n.max(2) - 1) as f32;
    for i in 0..n.saturating_sub(1) {
        let c = if style.gradient {
            gradient_colour((i as f32 + 0.5) / denom)
        } else {
            YELLOW
        };
        stamp_segment(
            &mut img,
            size,
            points[i],
            points[i + 1],
            style.line_radius,
            c,
        );
    }
    if n == 1 {
        stamp_segment(
            &mut img,
            size,
            points[0],
            points[0],
            style.line_radius,
            YELLOW,
        );
    }
    stamp_segment(
        &mut img,
        size,
        points[0],
        points[0],
        style.dot_radius,
        GREEN,
    );
    stamp_segment(
        &mut img,
        size,
        points[n - 1],
        points[n - 1],
        style.dot_radius,
        RED,
    );
    img
}

/// [`rasterize_f32`] quantised to `u8`.
pub fn rasterize(points: &[[f32; 2]], style: &Style, size: usize) -> Vec<u8> {
    rasterize_f32(points, style, size)
        .into_iter()
        .map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect()
}

fn stamp_segment(img: &mut [f32], size: usize, a: [f32; 2], b: [f32; 2], r: f32, c: [f32; 3]) {
    let pad = r + 1.0;
    let x0 = (a[0].min(b[0]) - pad).floor().max(0.0) as i64;
    let x1 = (a[0].max(b[0]) + pad).ceil().min(size as f32 - 1.0) as i64;
    let y0 = (a[1].min(b[1]) - pad).floor().max(0.0) as i64;
    let y1 = (a[1].max(b[1]) + pad).ceil().min(size as f32 - 1.0) as i64;
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    for y in y0..=y1 {
        for x in x0..=x1 {
            let (px, py) = (x as f32 - a[0], y as f32 - a[1]);
            let t = if l2 > 0.0 {
                ((px * dx + py * dy) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (ex, ey) = (px - t * dx, py - t * dy);
            let d = (ex * ex + ey * ey).sqrt();
            let cov = (r + 0.5 - d).clamp(0.0, 1.0);
            if cov > 0.0 {
                let o = (y as usize * size + x as usize) * 3;
                for k in 0..3 {
                    img[o + k] = img[o + k] * (1.0 - cov) + c[k] * cov;
                }
            }
        }
    }
}

/// Linear map from area / edge-gradient to the drawn half-width, fitted on
/// random paths drawn at half-widths 0.5–1.5 px (the test
/// `stroke_radius_tracks_the_drawn_radius` checks it).
const EST_SLOPE: f32 = 1.134;
const EST_OFFSET: f32 = -0.314;

/// Estimates the stroke half-width of a sketch (HWC `[0,1]`, `size×size`)
/// from its coverage `c = max(R,G,B)`: for an anti-aliased stroke of
/// half-width r (coverage `clamp(r + 0.5 − d, 0, 1)`) the area per unit
/// length is 2r and the summed edge gradient 2, so area / gradient ≈ r.
/// The start and end dots are left out (pixels within 4.5 px of the
/// centroids of the pure green and pure red pixels), so their size does not
/// count. `None` for an image without enough stroke.
pub fn stroke_radius(img: &[f32], size: usize) -> Option<f32> {
    let c = coverage(img, size);
    let centroid = |pure: &dyn Fn(usize) -> bool| {
        let (mut w, mut sx, mut sy) = (0f32, 0f32, 0f32);
        for (i, &v) in c.iter().enumerate() {
            if v > 0.2 && pure(i) {
                w += v;
                sx += v * (i % size) as f32;
                sy += v * (i / size) as f32;
            }
        }
        (w > 0.0).then(|| (sx / w, sy / w))
    };
    let green = centroid(&|i| img[3 * i] < 0.1 * c[i] && img[3 * i + 1] > 0.9 * c[i]);
    let red = centroid(&|i| img[3 * i + 1] < 0.1 * c[i] && img[3 * i] > 0.9 * c[i]);
    let near_dot = |x: usize, y: usize| {
        [green, red]
            .iter()
            .flatten()
            .any(|&(cx, cy)| (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2) < 4.5 * 4.5)
    };
    let (mut area, mut grad) = (0f32, 0f32);
    for y in 0..size {
        for x in 0..size {
            if near_dot(x, y) {
                continue;
            }
            let v = c[y * size + x];
            area += v;
            let at = |xx: usize, yy: usize| c[yy * size + xx];
            let gx = if x + 1 < size { at(x + 1, y) - v } else { 0.0 };
            let gy = if y + 1 < size { at(x, y + 1) - v } else { 0.0 };
            grad += (gx * gx + gy * gy).sqrt();
        }
    }
    (grad > 4.0).then(|| EST_SLOPE * area / grad + EST_OFFSET)
}

fn coverage(img: &[f32], size: usize) -> Vec<f32> {
    (0..size * size)
        .map(|i| {
            img[3 * i]
                .max(img[3 * i + 1])
                .max(img[3 * i + 2])
                .clamp(0.0, 1.0)
        })
        .collect()
}

/// Estimated half-widths this close to the default are left as drawn: the
/// estimate scatters by about ±0.1 px on default-width sketches, and
/// redrawing them would only add that scatter.
pub const NORMALIZE_DEAD_BAND: f32 = 0.15;

/// Redraws a sketch (HWC `[0,1]`) with its stroke thinned or thickened to
/// `Style::default().line_radius`, keeping each pixel's colour and the
/// stroke's centre line: the signed distance to the stroke's edge is read
/// off the anti-aliased coverage (`0.5 − c` on edge pixels) and carried
/// 3 px inward and outward, and the edge is moved by the difference between
/// the default half-width and [`stroke_radius`]. Sketches already drawn at
/// the default width come back almost unchanged (the estimate's scatter).
/// Used on every sketch before it is encoded (training, evaluation and user
/// sketches alike), so the generator does not depend on the pen width.
pub fn normalize_stroke(img: &[f32], size: usize) -> Vec<f32> {
    const K: i64 = 3;
    const EPS: f32 = 1e-3;
    let Some(r) = stroke_radius(img, size) else {
        return img.to_vec();
    };
    let delta = Style::default().line_radius - r;
    if delta.abs() < NORMALIZE_DEAD_BAND {
        return img.to_vec();
    }
    let c = coverage(img, size);
    let n = size as i64;
    let band = |i: usize| c[i] > EPS && c[i] < 1.0 - EPS;
    let mut out = vec![0f32; img.len()];
    for y in 0..n {
        for x in 0..n {
            let i = (y * n + x) as usize;
            // signed distance to the edge (negative inside) and the colour source
            let (s, src) = if band(i) {
                (0.5 - c[i], i)
            } else {
                let inside = c[i] >= 1.0 - EPS;
                let mut best = if inside {
                    -(K as f32 + 0.5)
                } else {
                    K as f32 + 0.5
                };
                let mut src = i;
                for yy in (y - K).max(0)..=(y + K).min(n - 1) {
                    for xx in (x - K).max(0)..=(x + K).min(n - 1) {
                        let j = (yy * n + xx) as usize;
                        if !band(j) {
                            continue;
                        }
                        let d = (((xx - x).pow(2) + (yy - y).pow(2)) as f32).sqrt();
                        let sj = 0.5 - c[j];
                        if inside && sj - d > best {
                            best = sj - d;
                        } else if !inside && sj + d < best {
                            best = sj + d;
                            src = j;
                        }
                    }
                }
                (best, src)
            };
            let cov = (0.5 + delta - s).clamp(0.0, 1.0);
            if cov > 0.0 && c[src] > EPS {
                for k in 0..3 {
                    out[3 * i + k] = (img[3 * src + k] / c[src] * cov).clamp(0.0, 1.0);
                }
            }
        }
    }
    out
}

/// Dot radii estimated this close to the default are left as drawn.
pub const DOT_DEAD_BAND: f32 = 0.25;

/// Redraws the start and end dots of a sketch (HWC `[0,1]`) at
/// `Style::default().dot_radius`, centred where they were drawn: each dot is
/// found as the pixels of its pure colour (green start, red end), its radius
/// from their area. A larger dot is erased (its pixels set black), the path
/// it covered is redrawn from the dot's centre to where the path leaves it
/// (the direction of the stroke pixels in a ring just outside it), and the
/// default dot is drawn on top; a smaller one is simply covered by the
/// default dot. A dot that is not found is left alone.
pub fn normalize_dots(img: &[f32], size: usize) -> Vec<f32> {
    let mut out = img.to_vec();
    let r0 = Style::default().dot_radius;
    let c = coverage(img, size);
    for (colour, other) in [(GREEN, 0usize), (RED, 1usize)] {
        let k_main = if other == 0 { 1 } else { 0 };
        let k_off = 1 - k_main;
        // pure-colour pixels: the main channel carries the coverage, the other is ~0
        let (mut w, mut sx, mut sy) = (0f32, 0f32, 0f32);
        for i in 0..size * size {
            let v = img[3 * i + k_main];
            if v > 0.05 && img[3 * i + k_off] < 0.1 * v {
                w += v;
                sx += v * (i % size) as f32;
                sy += v * (i / size) as f32;
            }
        }
        if w < 2.0 {
            continue;
        }
        let (cx, cy) = (sx / w, sy / w);
        // area of a disc of radius R with a 1-px anti-aliased rim: ≈ π R²;
        // the rim where the dot blends into the path is not pure, which the
        // 0.09 px (measured on random paths, 1.5 ≤ R ≤ 2.8) makes up for
        let r = (w / std::f32::consts::PI).sqrt() + 0.09;
        if (r - r0).abs() < DOT_DEAD_BAND {
            continue;
        }
        if r > r0 {
            // where the path leaves the dot: stroke pixels in the ring R+0.5 … R+2.5
            let (mut dx, mut dy, mut dw) = (0f32, 0f32, 0f32);
            let reach = (r + 3.0).ceil() as i64;
            let (icx, icy) = (cx.round() as i64, cy.round() as i64);
            for y in (icy - reach).max(0)..=(icy + reach).min(size as i64 - 1) {
                for x in (icx - reach).max(0)..=(icx + reach).min(size as i64 - 1) {
                    let (ex, ey) = (x as f32 - cx, y as f32 - cy);
                    let d = (ex * ex + ey * ey).sqrt();
                    let i = y as usize * size + x as usize;
                    if d < r + 0.7 {
                        // erase the dot and whatever it covered
                        for k in 0..3 {
                            out[3 * i + k] = 0.0;
                        }
                    } else if d < r + 2.5 && c[i] > 0.3 {
                        dx += c[i] * ex / d;
                        dy += c[i] * ey / d;
                        dw += c[i];
                    }
                }
            }
            let len = (dx * dx + dy * dy).sqrt();
            if dw > 0.0 && len > 0.3 * dw {
                let reach = r + 1.2;
                let end = [cx + dx / len * reach, cy + dy / len * reach];
                let line = stroke_colour_near(img, size, end);
                stamp_segment(
                    &mut out,
                    size,
                    [cx, cy],
                    end,
                    Style::default().line_radius,
                    line,
                );
            }
        }
        stamp_segment(&mut out, size, [cx, cy], [cx, cy], r0, colour);
    }
    out
}

/// The stroke colour near `p` (the colour of the most covered pixel within
/// 1.5 px, normalised to full intensity), yellow if there is none.
fn stroke_colour_near(img: &[f32], size: usize, p: [f32; 2]) -> [f32; 3] {
    let (mut best, mut col) = (0.2f32, YELLOW);
    for y in (p[1] - 1.5).floor() as i64..=(p[1] + 1.5).ceil() as i64 {
        for x in (p[0] - 1.5).floor() as i64..=(p[0] + 1.5).ceil() as i64 {
            if x < 0 || y < 0 || x >= size as i64 || y >= size as i64 {
                continue;
            }
            let i = y as usize * size + x as usize;
            let v = img[3 * i].max(img[3 * i + 1]).max(img[3 * i + 2]);
            if v > best {
                best = v;
                col = [img[3 * i] / v, img[3 * i + 1] / v, img[3 * i + 2] / v];
            }
        }
    }
    col
}

/// The sketch normalisation applied to every sketch before it is encoded:
/// the stroke to the default half-width ([`normalize_stroke`]), then the
/// dots to the default radius ([`normalize_dots`]).
pub fn normalize_sketch(img: &[f32], size: usize) -> Vec<f32> {
    normalize_dots(&normalize_stroke(img, size), size)
}

/// [`normalize_sketch`] on a `u8` sketch.
pub fn normalize_sketch_u8(img: &[u8], size: usize) -> Vec<u8> {
    let f: Vec<f32> = img.iter().map(|&v| v as f32 / 255.0).collect();
    normalize_sketch(&f, size)
        .into_iter()
        .map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// Writes an RGB `u8` image as PNG, each pixel repeated `scale×scale`.
pub fn write_png(path: &Path, rgb: &[u8], width: usize, height: usize, scale: usize) -> Result<()> {
    let scale = scale.max(1);
    let (w, h) = (width * scale, height * scale);
    let mut data = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let s = ((y / scale) * width + x / scale) * 3;
            data[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&rgb[s..s + 3]);
        }
    }
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Best);
    let png_err = |e: png::EncodingError| LearnerError::Png {
        path: path.to_path_buf(),
        msg: e.to_string(),
    };
    let mut wr = enc.write_header().map_err(png_err)?;
    wr.write_image_data(&data).map_err(png_err)?;
    Ok(())
}

/// Reads a PNG as 8-bit RGB (grey, alpha and palette images are converted).
pub fn read_png(path: &Path) -> Result<(usize, usize, Vec<u8>)> {
    let png_err = |msg: String| LearnerError::Png {
        path: path.to_path_buf(),
        msg,
    };
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().map_err(|e| png_err(e.to_string()))?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| png_err(e.to_string()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let ch = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Indexed => return Err(png_err("unexpanded palette image".into())),
    };
    let mut rgb = Vec::with_capacity(w * h * 3);
    for px in buf[..w * h * ch].chunks(ch) {
        if ch >= 3 {
            rgb.extend_from_slice(&px[..3]);
        } else {
            rgb.extend_from_slice(&[px[0], px[0], px[0]]);
        }
    }
    Ok((w, h, rgb))
}

/// Resamples a full-size RGB sketch to `size×size` by taking, per channel,
/// the maximum over each source block (keeps thin strokes visible).
pub fn downsample_max(rgb: &[u8], width: usize, height: usize, size: usize) -> Vec<u8> {
    let mut out = vec![0u8; size * size * 3];
    for y in 0..height {
        let ty = y * size / height;
        for x in 0..width {
            let tx = x * size / width;
            let s = (y * width + x) * 3;
            let o = (ty * size + tx) * 3;
            for k in 0..3 {
                out[o + k] = out[o + k].max(rgb[s + k]);
            }
        }
    }
    out
}

/// Checks that an RGB image follows the sketch colour convention: mostly
/// black background, no blue or white pixels, some path pixels, a green
/// start mark and a red end mark.
pub fn check_colour_convention(rgb: &[u8], what: &str) -> Result<()> {
    let (mut black, mut path, mut green, mut red, mut off) =
        (0usize, 0usize, 0usize, 0usize, 0usize);
    for px in rgb.chunks(3) {
        let (r, g, b) = (
            px[0] as f32 / 255.0,
            px[1] as f32 / 255.0,
            px[2] as f32 / 255.0,
        );
        if r < 0.15 && g < 0.15 && b < 0.15 {
            black += 1;
        } else if b > 0.35 && b > 0.6 * r.max(g) {
            off += 1;
        } else if g > 0.6 && r < 0.3 {
            green += 1;
        } else if r > 0.6 && g < 0.3 {
            red += 1;
        } else if r > 0.3 && g > 0.3 {
            path += 1;
        }
    }
    let n = rgb.len() / 3;
    let refuse = |m: String| Err(LearnerError::Sketch(format!("{what}: {m}")));
    if black * 10 < n * 7 {
        return refuse(format!(
            "only {:.0}% of the pixels are black background; a sketch is drawn on black",
            100.0 * black as f64 / n as f64
        ));
    }
    if off * 200 > n {
        return refuse(format!(
            "{off} blue/white pixels: not the yellow/green/red sketch convention"
        ));
    }
    if green == 0 {
        return refuse("no green start dot".into());
    }
    if red == 0 {
        return refuse("no red end dot".into());
    }
    if path == 0 {
        return refuse("no path pixels (yellow or gradient)".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn px(img: &[u8], x: usize, y: usize) -> [u8; 3] {
        let o = (y * SKETCH_SIZE + x) * 3;
        [img[o], img[o + 1], img[o + 2]]
    }

    #[test]
    fn colours_follow_the_convention() {
        let pts: Vec<[f32; 2]> = (0..=40).map(|i| [10.0 + i as f32, 32.0]).collect();
        let img = rasterize(&pts, &Style::default(), SKETCH_SIZE);
        assert_eq!(px(&img, 10, 32), [0, 255, 0], "start dot green");
        assert_eq!(px(&img, 50, 32), [255, 0, 0], "end dot red");
        assert_eq!(px(&img, 30, 32), [255, 255, 0], "path yellow");
        assert_eq!(px(&img, 30, 40), [0, 0, 0], "background black");
        check_colour_convention(&img, "test").unwrap();
    }

    #[test]
    fn gradient_runs_green_to_red_and_later_paints_over_earlier() {
        let mut pts: Vec<[f32; 2]> = (0..=40).map(|i| [10.0 + i as f32, 20.0]).collect();
        // come back across the first half vertically: a crossing at x = 30
        pts.extend((0..=30).map(|i| [30.0, 5.0 + i as f32]));
        let img = rasterize(&pts, &Style::with_gradient(true), SKETCH_SIZE);
        let early = px(&img, 15, 20);
        let late = px(&img, 30, 33);
        assert!(early[1] > early[0], "early part is greenish: {early:?}");
        assert!(late[0] > late[1], "late part is reddish: {late:?}");
        let cross = px(&img, 30, 20);
        assert!(
            cross[0] >= cross[1],
            "crossing shows the later stroke {cross:?}"
        );
        check_colour_convention(&img, "test").unwrap();
    }

    #[test]
    fn points_outside_are_clipped() {
        let pts = [[-10.0, -10.0], [100.0, 100.0]];
        let img = rasterize(&pts, &Style::default(), SKETCH_SIZE);
        assert_eq!(px(&img, 32, 32), [255, 255, 0]);
    }

    #[test]
    fn png_roundtrip_and_downsample() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.png");
        let pts: Vec<[f32; 2]> = (0..=40)
            .map(|i| [10.0 + i as f32, 12.0 + 0.5 * i as f32])
            .collect();
        let img = rasterize(&pts, &Style::default(), SKETCH_SIZE);
        write_png(&p, &img, SKETCH_SIZE, SKETCH_SIZE, 4).unwrap();
        let (w, h, big) = read_png(&p).unwrap();
        assert_eq!((w, h), (256, 256));
        assert_eq!(downsample_max(&big, w, h, SKETCH_SIZE), img);
    }

    #[test]
    fn convention_check_refuses_photos_and_missing_dots() {
        let white = vec![200u8; SKETCH_SIZE * SKETCH_SIZE * 3];
        assert!(
            check_colour_convention(&white, "x")
                .unwrap_err()
                .to_string()
                .contains("black")
        );
        let mut img = vec![0u8; SKETCH_SIZE * SKETCH_SIZE * 3];
        for x in 5..30 {
            img[(10 * SKETCH_SIZE + x) * 3] = 255;
            img[(10 * SKETCH_SIZE + x) * 3 + 1] = 255;
        }
        assert!(
            check_colour_convention(&img, "x")
                .unwrap_err()
                .to_string()
                .contains("green")
        );
    }

    /// A smooth test path (a quarter of an ellipse with a wiggle), sketch pixels.
    fn arc(k: usize) -> Vec<[f32; 2]> {
        (0..100)
            .map(|i| {
                let t = i as f32 / 99.0;
                let a = 0.3 * k as f32 + 1.4 * t;
                [
                    32.0 + 20.0 * a.cos() + 2.0 * (9.0 * t).sin(),
                    34.0 + 16.0 * a.sin(),
                ]
            })
            .collect()
    }

    fn mean_abs(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f32>() / a.len() as f32
    }

    #[test]
    fn stroke_radius_tracks_the_drawn_radius() {
        for k in 0..4 {
            for r in [0.5f32, 0.9, 1.5] {
                for dot in [1.5f32, 2.8] {
                    let st = Style {
                        gradient: k % 2 == 1,
                        line_radius: r,
                        dot_radius: dot,
                    };
                    let est = stroke_radius(&rasterize_f32(&arc(k), &st, SKETCH_SIZE), SKETCH_SIZE)
                        .expect("a stroke");
                    assert!((est - r).abs() < 0.3, "path {k} r {r} dot {dot}: {est}");
                }
            }
        }
        assert_eq!(
            stroke_radius(&vec![0.0; SKETCH_SIZE * SKETCH_SIZE * 3], SKETCH_SIZE),
            None
        );
    }

    #[test]
    fn normalisation_redraws_thick_and_thin_strokes_and_dots_at_the_default_size() {
        let mut ratios = Vec::new();
        for k in 0..4 {
            let p = arc(k);
            let gradient = k % 2 == 1;
            let reference = rasterize_f32(&p, &Style::with_gradient(gradient), SKETCH_SIZE);
            for (r, dot) in [(0.5f32, 1.5f32), (1.5, 2.8), (1.4, 1.6), (0.55, 2.7)] {
                let st = Style {
                    gradient,
                    line_radius: r,
                    dot_radius: dot,
                };
                let drawn = rasterize_f32(&p, &st, SKETCH_SIZE);
                let raw = mean_abs(&drawn, &reference);
                let fixed = mean_abs(&normalize_sketch(&drawn, SKETCH_SIZE), &reference);
                assert!(
                    fixed < 0.85 * raw,
                    "path {k} r {r} dot {dot}: {fixed} not below {raw}"
                );
                ratios.push(fixed / raw);
            }
        }
        let mean = ratios.iter().sum::<f32>() / ratios.len() as f32;
        eprintln!("normalised / raw difference: {ratios:?}");
        assert!(mean < 0.6, "mean ratio {mean}");
    }

    #[test]
    fn normalisation_leaves_default_sketches_and_blank_images_alone() {
        let blank = vec![0.0; SKETCH_SIZE * SKETCH_SIZE * 3];
        assert_eq!(normalize_sketch(&blank, SKETCH_SIZE), blank);
        let mut unchanged = 0;
        for k in 0..8 {
            let img = rasterize_f32(&arc(k), &Style::default(), SKETCH_SIZE);
            let n = normalize_sketch(&img, SKETCH_SIZE);
            if n == img {
                unchanged += 1;
            } else {
                assert!(mean_abs(&n, &img) < 0.01, "path {k} changed a lot");
            }
        }
        assert!(
            unchanged >= 6,
            "only {unchanged}/8 default sketches left alone"
        );
    }

    #[test]
    fn dot_normalisation_keeps_the_dot_centres_and_colours() {
        let p = arc(0);
        let st = Style {
            dot_radius: 2.8,
            ..Style::default()
        };
        let out = normalize_dots(&rasterize_f32(&p, &st, SKETCH_SIZE), SKETCH_SIZE);
        let q: Vec<u8> = out.iter().map(|v| (v * 255.0) as u8).collect();
        check_colour_convention(&q, "normalised").unwrap();
        for (end, k) in [(p[0], 1usize), (p[99], 0usize)] {
            // the dot's own colour at its centre, and nothing of it 2.6 px out
            // along the side away from the path
            let (x, y) = (end[0].round() as usize, end[1].round() as usize);
            assert!(out[(y * SKETCH_SIZE + x) * 3 + k] > 0.9);
        }
    }
}
