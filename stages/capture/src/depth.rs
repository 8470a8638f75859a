//! The simulated camera's depth channel: an RGB-D camera's depth image beside each frame.
//!
//! A front camera sees a box's motion on the front plane; a box dragged a centimetre towards
//! the aisle barely changes its picture (0.4 % larger at rack distance). A picking cell's
//! camera is usually an RGB-D one, and its depth image sees that motion directly. The
//! renderer gives the exact depth of what each pixel shows (the same faces the picture
//! shows, [`crate::render_posed_depth`]); [`depth_reading`] makes a sensor's reading of it:
//! millimetres along the camera's axis, 0 where the sensor has no reading (the ROS `16UC1`
//! depth convention, what RealSense and Azure Kinect drivers publish).

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use stackpick_twin::generate::mix_seed;

/// How an active-stereo depth sensor reads a scene.
///
/// The default is an Intel RealSense D415 at 1280 × 720: Intel's depth RMS error formula,
/// `z² × subpixel / (focal length × baseline)`, with a subpixel of 0.08, 1 005 px (its 65°
/// field of view over 1 280 px) and its 55 mm baseline, gives 1.45 mm at 1 m (9.8 mm at the
/// rack's 2.6 m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthSensor {
    /// RMS error of one pixel's reading at 1 m (m); it grows with the square of the distance.
    pub rms_at_1m: f64,
    /// Share of pixels with no reading (drop-outs; besides the edges, which never read).
    pub dropout: f64,
    /// Size (px) of the blocks the stereo matcher's errors are shared over: half of each
    /// pixel's error is common to its neighbourhood of this size.
    pub block_px: u32,
    /// A step in depth larger than this share of the distance between two neighbouring
    /// pixels leaves both without reading (the matcher fails where one eye sees what the
    /// other cannot).
    pub edge_share: f64,
}

impl Default for DepthSensor {
    fn default() -> Self {
        Self {
            rms_at_1m: 0.00145,
            dropout: 0.02,
            block_px: 6,
            edge_share: 0.01,
        }
    }
}

impl DepthSensor {
    /// One pixel's RMS error at distance `z` (m).
    pub fn rms_at(&self, z: f64) -> f64 {
        self.rms_at_1m * z * z
    }
}

/// A draw of mean 0 and variance 1 from four uniforms (Irwin–Hall, within ±3.46): a pixel's
/// own error, cheaper than [`gauss`] (with it a 1280 × 720 reading took 21 ms where it took
/// 35 with Box–Muller, beside two `bench twin` runs).
fn quick_gauss(r: &mut Pcg64Mcg) -> f64 {
    let x: u64 = r.random();
    let sum: f64 = (0..4)
        .map(|k| ((x >> (16 * k)) & 0xffff) as f64 / 65_536.0)
        .sum();
    (sum - 2.0) * 3f64.sqrt()
}

/// A standard normal draw (Box–Muller).
fn gauss(r: &mut Pcg64Mcg) -> f64 {
    let u1: f64 = r.random::<f64>().max(1e-300);
    let u2: f64 = r.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The sensor's reading of the exact depth `truth` (m along the camera's axis per pixel,
/// row-major, `width` × `height`; 0 or not finite: nothing there) for frame `seq` of `seed`:
/// millimetres, 0 where there is no reading.
///
/// Each reading is the truth plus one offset for the whole frame (the sensor's drift between
/// frames, RMS `rms_at_1m` × 1 m), plus an error of RMS [`DepthSensor::rms_at`] made of a
/// part shared over blocks of `block_px` (smoothly interpolated) and a part of its own, in
/// equal shares; rounded to the millimetre (within the format's 1–65 535 mm). Pixels at a
/// depth step and a random `dropout` share read nothing.
pub fn depth_reading(
    truth: &[f32],
    width: u32,
    height: u32,
    s: &DepthSensor,
    seed: u64,
    seq: u64,
) -> Vec<u16> {
    let (w, h) = (width as usize, height as usize);
    assert_eq!(truth.len(), w * h, "a depth image of {w} × {h}");
    let mut r = Pcg64Mcg::seed_from_u64(mix_seed(seed ^ 0xde_9714, seq));
    let offset = s.rms_at_1m * gauss(&mut r);
    let b = s.block_px.max(1) as usize;
    let (gw, gh) = (w / b + 2, h / b + 2);
    let grid: Vec<f64> = (0..gw * gh).map(|_| gauss(&mut r)).collect();
    let at = |u: usize, v: usize| -> f64 {
        let t = f64::from(truth[v * w + u]);
        if t.is_finite() { t } else { 0.0 }
    };
    let half = std::f64::consts::FRAC_1_SQRT_2;
    // The interpolation's weights repeat every block: 1 / the norm of each, for a shared part
    // of variance 1 wherever the pixel lies in its block.
    let inv_norm: Vec<f64> = (0..b * b)
        .map(|k| {
            let (fx, fy) = ((k % b) as f64 / b as f64, (k / b) as f64 / b as f64);
            let (a, c) = ((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy));
            let (d, e) = ((1.0 - fx) * fy, fx * fy);
            1.0 / (a * a + c * c + d * d + e * e).sqrt()
        })
        .collect();
    let drop_below = (s.dropout.clamp(0.0, 1.0) * f64::from(u32::MAX)) as u32;
    let mut out = vec![0u16; w * h];
    for v in 0..h {
        let gy = v as f64 / b as f64;
        let (y0, fy) = (gy.floor() as usize, gy.fract());
        for u in 0..w {
            let z = at(u, v);
            // Draw every pixel's numbers whether it reads or not: one pixel's reading does not
            // depend on whether its neighbours read.
            let white = quick_gauss(&mut r);
            let drop = r.random::<u32>() < drop_below;
            if z <= 0.0 || drop {
                continue;
            }
            let step = s.edge_share * z;
            let jump = [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)]
                .iter()
                .any(|(du, dv)| {
                    let (nu, nv) = (u as i64 + du, v as i64 + dv);
                    if nu < 0 || nv < 0 || nu >= w as i64 || nv >= h as i64 {
                        return false;
                    }
                    let n = at(nu as usize, nv as usize);
                    n <= 0.0 || (n - z).abs() > step
                });
            if jump {
                continue;
            }
            let gx = u as f64 / b as f64;
            let (x0, fx) = (gx.floor() as usize, gx.fract());
            let wts = [
                (1.0 - fx) * (1.0 - fy),
                fx * (1.0 - fy),
                (1.0 - fx) * fy,
                fx * fy,
            ];
            let g = [
                grid[y0 * gw + x0],
                grid[y0 * gw + x0 + 1],
                grid[(y0 + 1) * gw + x0],
                grid[(y0 + 1) * gw + x0 + 1],
            ];
            let shared =
                wts.iter().zip(g).map(|(a, b)| a * b).sum::<f64>() * inv_norm[(v % b) * b + u % b];
            let e = s.rms_at(z) * half * (shared + white);
            let mm = ((z + offset + e) * 1000.0).round();
            out[v * w + u] = mm.clamp(1.0, f64::from(u16::MAX)) as u16;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a flat wall at 2 m the readings scatter around 2 m with the stated RMS (the shared
    /// part and the pixel's own part together), and a random share near `dropout` reads nothing.
    #[test]
    fn a_flat_wall_reads_with_the_stated_error() {
        let (w, h) = (320u32, 240u32);
        let truth = vec![2.0f32; (w * h) as usize];
        let s = DepthSensor::default();
        let mut errs = Vec::new();
        let mut none = 0usize;
        for seq in 0..4 {
            let d = depth_reading(&truth, w, h, &s, 3, seq);
            let read: Vec<f64> = d
                .iter()
                .filter(|&&m| m > 0)
                .map(|&m| f64::from(m) / 1000.0)
                .collect();
            none += d.len() - read.len();
            // The frame's own offset taken out: the error around the frame's mean.
            let mean = read.iter().sum::<f64>() / read.len() as f64;
            assert!((mean - 2.0).abs() < 4.0 * s.rms_at_1m, "mean {mean}");
            errs.extend(read.iter().map(|z| z - mean));
        }
        let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        // The 1 mm rounding adds (1 mm)² / 12 to the variance.
        let want = (s.rms_at(2.0).powi(2) + 1e-6 / 12.0).sqrt();
        assert!((rms / want - 1.0).abs() < 0.05, "rms {rms} want {want}");
        let share = none as f64 / (4 * w * h) as f64;
        assert!((share - s.dropout).abs() < 0.005, "share {share}");
    }

    /// Nothing reads where nothing is, nor on either side of a step in depth; two frames of
    /// the same scene read apart (each its own noise), one frame twice reads the same.
    #[test]
    fn edges_and_empty_pixels_read_nothing() {
        let (w, h) = (40u32, 10u32);
        let mut truth = vec![2.0f32; (w * h) as usize];
        for v in 0..h as usize {
            truth[v * w as usize] = 0.0;
            for u in 20..w as usize {
                truth[v * w as usize + u] = 2.1;
            }
        }
        let s = DepthSensor {
            dropout: 0.0,
            ..DepthSensor::default()
        };
        let d = depth_reading(&truth, w, h, &s, 1, 0);
        for v in 0..h as usize {
            let row = &d[v * w as usize..(v + 1) * w as usize];
            assert_eq!(row[0], 0, "nothing there");
            assert_eq!(row[1], 0, "beside nothing");
            assert_eq!((row[19], row[20]), (0, 0), "either side of the 10 cm step");
            assert!(row[2..19].iter().chain(&row[21..]).all(|&m| m > 0));
        }
        assert_eq!(d, depth_reading(&truth, w, h, &s, 1, 0));
        assert_ne!(d, depth_reading(&truth, w, h, &s, 1, 1));
    }
}
