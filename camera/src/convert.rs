//! Pixel conversion into a caller's buffer: the source's centre square
//! (the shorter side), resized by nearest neighbour to `size × size`, as
//! RGB8 rows top-down. No allocation.

/// Source pixel layouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// 8-bit R G B.
    Rgb3,
    /// 4:2:2 Y0 U Y1 V (two pixels in four bytes), the common UVC format.
    Yuyv,
}

/// One source image.
#[derive(Debug, Clone, Copy)]
pub struct Image<'a> {
    /// The bytes.
    pub data: &'a [u8],
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Bytes per row.
    pub stride: u32,
    /// Layout.
    pub layout: Layout,
}

impl Image<'_> {
    /// Checks the geometry against the data (a short buffer is an error).
    pub fn check(&self) -> Result<(), String> {
        let bpp = match self.layout {
            Layout::Rgb3 => 3,
            Layout::Yuyv => 2,
        };
        if self.width == 0 || self.height == 0 {
            return Err(format!("empty image {}×{}", self.width, self.height));
        }
        if self.layout == Layout::Yuyv && !self.width.is_multiple_of(2) {
            return Err(format!("YUYV with an odd width {}", self.width));
        }
        if (self.stride as u64) < self.width as u64 * bpp {
            return Err(format!("stride {} < {} × {bpp}", self.stride, self.width));
        }
        let need = self.stride as u64 * (self.height as u64 - 1) + self.width as u64 * bpp;
        if (self.data.len() as u64) < need {
            return Err(format!(
                "{} bytes for {}×{} stride {} ({need} needed)",
                self.data.len(),
                self.width,
                self.height,
                self.stride
            ));
        }
        Ok(())
    }
}

fn clamp8(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

/// BT.601 limited range YCbCr → RGB, integer arithmetic.
fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = y as i32 - 16;
    let d = u as i32 - 128;
    let e = v as i32 - 128;
    [
        clamp8((298 * c + 409 * e + 128) >> 8),
        clamp8((298 * c - 100 * d - 208 * e + 128) >> 8),
        clamp8((298 * c + 516 * d + 128) >> 8),
    ]
}

/// Writes `img`'s centre square, resized to `size × size`, as RGB8 into
/// `out` (exactly `size² × 3` bytes). `img` must pass [`Image::check`].
pub fn crop_resize_rgb(img: &Image<'_>, size: u32, out: &mut [u8]) {
    debug_assert_eq!(out.len(), (size * size * 3) as usize);
    let side = img.width.min(img.height);
    let (x0, y0) = ((img.width - side) / 2, (img.height - side) / 2);
    for oy in 0..size {
        // The source pixel at the centre of the output pixel.
        let sy = y0 + ((2 * oy + 1) * side / (2 * size)).min(side - 1);
        let row = &img.data[(sy * img.stride) as usize..];
        for ox in 0..size {
            let sx = x0 + ((2 * ox + 1) * side / (2 * size)).min(side - 1);
            let rgb = match img.layout {
                Layout::Rgb3 => {
                    let i = (sx * 3) as usize;
                    [row[i], row[i + 1], row[i + 2]]
                }
                Layout::Yuyv => {
                    let pair = ((sx / 2) * 4) as usize;
                    let y = if sx.is_multiple_of(2) {
                        row[pair]
                    } else {
                        row[pair + 2]
                    };
                    yuv_to_rgb(y, row[pair + 1], row[pair + 3])
                }
            };
            let o = ((oy * size + ox) * 3) as usize;
            out[o..o + 3].copy_from_slice(&rgb);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_centre_square_is_taken_and_resized() {
        // 8×4 RGB: left half red, right half blue; the centre square is
        // columns 2..6: its left half red, right half blue.
        let (w, h) = (8u32, 4u32);
        let mut data = vec![0u8; (w * h * 3) as usize];
        for y in 0..h {
            for x in 0..w {
                let i = ((y * w + x) * 3) as usize;
                data[i..i + 3].copy_from_slice(if x < 4 { &[255, 0, 0] } else { &[0, 0, 255] });
            }
        }
        let img = Image {
            data: &data,
            width: w,
            height: h,
            stride: w * 3,
            layout: Layout::Rgb3,
        };
        img.check().unwrap();
        let mut out = vec![0u8; 2 * 2 * 3];
        crop_resize_rgb(&img, 2, &mut out);
        assert_eq!(&out[0..3], &[255, 0, 0]);
        assert_eq!(&out[3..6], &[0, 0, 255]);
    }

    #[test]
    fn yuyv_greys_and_colours_convert() {
        // One pair: Y 235 (white) / Y 16 (black), neutral chroma.
        let data = [235u8, 128, 16, 128];
        let img = Image {
            data: &data,
            width: 2,
            height: 1,
            stride: 4,
            layout: Layout::Yuyv,
        };
        img.check().unwrap();
        // 1×1 of a 2×1 image: the centre square is one pixel (x 0).
        let mut out = [0u8; 3];
        crop_resize_rgb(&img, 1, &mut out);
        assert_eq!(out, [255, 255, 255]);
        assert_eq!(yuv_to_rgb(16, 128, 128), [0, 0, 0]);
        // Pure red in BT.601: Y 81, U 90, V 240.
        let r = yuv_to_rgb(81, 90, 240);
        assert!(r[0] > 240 && r[1] < 20 && r[2] < 20, "{r:?}");
    }

    #[test]
    fn a_short_buffer_is_refused() {
        let data = [0u8; 10];
        let img = Image {
            data: &data,
            width: 4,
            height: 4,
            stride: 12,
            layout: Layout::Rgb3,
        };
        assert!(img.check().unwrap_err().contains("needed"));
        let img = Image {
            data: &data,
            width: 3,
            height: 1,
            stride: 6,
            layout: Layout::Yuyv,
        };
        assert!(img.check().unwrap_err().contains("odd width"));
    }
}
