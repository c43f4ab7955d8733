//! The one sketch rasteriser, used for training data and user sketches alike,
//! and PNG input/output.
//!
//! A sketch is a `S×S` RGB image (S = [`SKETCH_SIZE`] = 64), black
//! background, the path in yellow (or, in the gradient style, coloured
//! green → yellow → red along time), a green dot at the start and a red dot
//! at the end. Coordinates are sketch pixels with pixel centres at integers
//! (x right, y down). Images are stored row-major HWC `u8`.
use crate::error::{LearnerError, Result, io_err};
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
}
