//! What the learned segmenter's network takes and gives, shared by its trainer
//! (`stackpick_train::seg`) and its runner ([`crate::model`]): the frame shrunk by an integer
//! `scale` (the mean of each `scale` × `scale` block), zero-padded at the right and bottom to
//! the network's input size, RGB planes in [0, 1]; out come three logits (background,
//! interior, seam) per cell of `stride` input pixels ([`NET_STRIDE`] unless the card says
//! otherwise), that is `stride · scale` frame pixels. The padded cells are background in the
//! targets.

use image::RgbImage;

use crate::maps::{BACKGROUND, NET_STRIDE, maps_of_ids};

/// How a network is fed: the frame shrunk by `scale`, padded to `height` × `width`; its map
/// has a cell every `stride` input pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct NetShape {
    pub scale: u32,
    pub height: u32,
    pub width: u32,
    /// Input pixels a map cell along each axis (cards before the stride-2 network have none:
    /// [`NET_STRIDE`]).
    #[serde(default = "net_stride")]
    pub stride: u32,
}

fn net_stride() -> u32 {
    NET_STRIDE
}

impl NetShape {
    /// Frame pixels a map cell.
    pub fn cell_px(&self) -> u32 {
        self.stride * self.scale
    }

    /// The map's width and height (cells).
    pub fn map(&self) -> (u32, u32) {
        (self.width / self.stride, self.height / self.stride)
    }

    /// The padded input for frames of `w` × `h`: the smallest multiple of 16 at or above the
    /// shrunk frame; a map cell every [`NET_STRIDE`] input pixels.
    pub fn for_frame(w: u32, h: u32, scale: u32) -> Self {
        let up = |n: u32| n.div_ceil(scale).div_ceil(16) * 16;
        Self {
            scale,
            height: up(h),
            width: up(w),
            stride: NET_STRIDE,
        }
    }

    /// The same input with a map cell every `stride` input pixels.
    pub fn with_stride(self, stride: u32) -> Self {
        Self { stride, ..self }
    }

    /// Whether a `w` × `h` frame fits the input once shrunk.
    pub fn check(&self, w: u32, h: u32) -> Result<(), String> {
        if w.div_ceil(self.scale) > self.width || h.div_ceil(self.scale) > self.height {
            return Err(format!(
                "a {w}×{h} frame shrunk by {} does not fit the network's input of {}×{} \
                 (the limit it was exported with)",
                self.scale, self.width, self.height
            ));
        }
        Ok(())
    }
}

/// The network's input for `img` (planes of `shape.height` × `shape.width`).
pub fn input_of(img: &RgbImage, shape: &NetShape) -> Result<Vec<f32>, String> {
    shape.check(img.width(), img.height())?;
    let s = shape.scale;
    let (w, h) = (shape.width as usize, shape.height as usize);
    let (sw, sh) = (img.width() / s, img.height() / s);
    let plane = w * h;
    let mut out = vec![0f32; 3 * plane];
    let raw = img.as_raw();
    let stride = img.width() as usize * 3;
    let norm = 1.0 / (255.0 * (s * s) as f32);
    for v in 0..sh as usize {
        for u in 0..sw as usize {
            let mut acc = [0u32; 3];
            for dv in 0..s as usize {
                let row = (v * s as usize + dv) * stride;
                for du in 0..s as usize {
                    let k = row + (u * s as usize + du) * 3;
                    for c in 0..3 {
                        acc[c] += u32::from(raw[k + c]);
                    }
                }
            }
            for c in 0..3 {
                out[c * plane + v * w + u] = acc[c] as f32 * norm;
            }
        }
    }
    Ok(out)
}

/// The training targets of a frame's ids (box id + 1 per pixel, frame `w` × `h`): the cells of
/// [`maps_of_ids`] at the network's cell size, padded with background to the map's size.
pub fn targets_of(ids: &[u16], w: u32, h: u32, shape: &NetShape) -> Vec<u8> {
    let (fw, fh, cells) = maps_of_ids(ids, w, h, shape.cell_px());
    let (mw, mh) = shape.map();
    let mut out = vec![BACKGROUND; (mw * mh) as usize];
    for j in 0..fh.min(mh) {
        for i in 0..fw.min(mw) {
            out[(j * mw + i) as usize] = cells[(j * fw + i) as usize];
        }
    }
    out
}

/// The class of each cell: the largest of its three logits (planes of `mw · mh`), the seam's
/// moved by `seam_bias` (the network was trained with seams weighted up: a negative bias
/// takes some of that back).
pub fn classes_of_logits(logits: &[f32], (mw, mh): (u32, u32), seam_bias: f32) -> Vec<u8> {
    let n = (mw * mh) as usize;
    (0..n)
        .map(|k| {
            let (b, i, s) = (logits[k], logits[n + k], logits[2 * n + k] + seam_bias);
            if i >= b && i >= s {
                crate::maps::INTERIOR
            } else if s >= b {
                crate::maps::SEAM
            } else {
                BACKGROUND
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Shrinking averages each block; the padding is zero; a frame too big is refused naming
    /// the limit.
    #[test]
    fn the_input_is_the_mean_of_each_block_then_zero_padding() {
        let mut img = RgbImage::new(6, 4);
        for (u, v, p) in img.enumerate_pixels_mut() {
            *p = image::Rgb([(u * 40) as u8, (v * 60) as u8, 255]);
        }
        let shape = NetShape::for_frame(6, 4, 2);
        assert_eq!((shape.width, shape.height), (16, 16));
        let x = input_of(&img, &shape).unwrap();
        let plane = 16 * 16;
        // Block (0, 0): red 0, 0, 40, 40 → 20; green 0, 0, 60, 60 → 30.
        assert!((x[0] - 20.0 / 255.0).abs() < 1e-6);
        assert!((x[plane] - 30.0 / 255.0).abs() < 1e-6);
        // Block (2, 1): red 160, 200 → 180.
        assert!((x[16 + 2] - 180.0 / 255.0).abs() < 1e-6);
        assert!((x[2 * plane + 16 + 2] - 1.0).abs() < 1e-6);
        assert_eq!(x[3], 0.0);
        assert_eq!(x[2 * 16], 0.0);
        let small = NetShape {
            scale: 2,
            height: 16,
            width: 16,
            stride: NET_STRIDE,
        };
        let err = input_of(&RgbImage::new(40, 4), &small).unwrap_err();
        assert!(err.contains("16×16"), "{err}");
    }

    /// Targets: a face's cells are interior where a whole cell and its border are the face's,
    /// seams where it meets the background, background in the padding.
    #[test]
    fn targets_are_the_maps_of_the_ids_padded_with_background() {
        let (w, h) = (40u32, 24u32);
        let mut ids = vec![0u16; (w * h) as usize];
        for v in 0..24 {
            for u in 0..24 {
                ids[(v * w + u) as usize] = 1;
            }
        }
        let shape = NetShape::for_frame(w, h, 2);
        assert_eq!(shape.cell_px(), 8);
        let (mw, mh) = shape.map();
        assert_eq!((mw, mh), (8, 4));
        let t = targets_of(&ids, w, h, &shape);
        // Cells 0 and 1 of the first row are inside the face; cell 2 (u 16..24, with its
        // border 15..25) and cell 3 (border 23..33) hold both; cell 4 none; 5.. are padding.
        assert_eq!(&t[..8], &[1, 1, 2, 2, 0, 0, 0, 0]);
        assert_eq!(&t[24..32], &[0; 8]);
        // A map cell every 2 input pixels: cells of 4 frame pixels, twice as many each way.
        let fine = shape.with_stride(2);
        assert_eq!((fine.cell_px(), fine.map()), (4, (16, 8)));
        let t = targets_of(&ids, w, h, &fine);
        // Cells 0–4 (u up to 20, border 21) inside the face; 5 (border 19..25) and 6 (23..29)
        // hold both; 7–9 none; 10.. padding.
        assert_eq!(&t[..16], &[1, 1, 1, 1, 1, 2, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        let logits = [
            vec![0.0, 1.0, 0.2, 0.0],
            vec![1.0, 0.0, 0.0, 0.5],
            vec![0.5, 0.0, 1.0, 0.0],
        ]
        .concat();
        assert_eq!(classes_of_logits(&logits, (2, 2), 0.0), vec![1, 0, 2, 1]);
        // Cell 2 (seam 1.0, background 0.2, interior 0) goes to the background with a bias of −1.
        assert_eq!(classes_of_logits(&logits, (2, 2), -1.0), vec![1, 0, 0, 1]);
    }
}
