//! The depth check: a box whose front came towards the aisle between the frames before and
//! after a step, read off an RGB-D camera's depth images (`stackpick_capture::depth`).
//!
//! A front camera sees a box's motion on the front plane only: a box dragged a centimetre
//! towards the aisle by the one pulled from under it moves less than a pixel in the picture.
//! Its front's depth changes by that centimetre. Each face seen before the step is read over
//! cells of [`CELL_PX`] inside it (an inset of the segmenter's edge error in from its
//! edges, less the pixels of the box pulled out): a cell's change is the mean change of its
//! pixels read in both frames (those that changed by more than [`GONE_M`] show another
//! surface, and are left out), a face's change the 20 %-trimmed mean of its cells' less the
//! frame's drift (the median of the faces' changes). A face moved when its change is beyond
//! both `min_move_m` and [`SIGMAS`] standard errors; the standard error is measured on the
//! step's own frames: the spread of the cells around their faces' changes over the square
//! root of the face's cells, or, where neighbouring cells' errors are shared (a stereo
//! matcher's are), twice the spread of 2 × 2 groups of cells. A face whose box left shows
//! what stood behind it, deeper by more than [`GONE_M`]: its pixels are left out, it keeps too
//! few cells for a verdict, and the comparison of faces judges it (missing).
//!
//! What came nearer by more than [`GONE_M`] is never what stood behind a box that left: the
//! boxes' fronts stand on the shelf's front plane, the pulled box's pixels are left out, and
//! only a box brought forward, or one that slid across a gap the face's pixels showed, puts
//! a nearer surface in a face. A face with [`MIN_CELLS`] cells or more that came nearer so
//! (each with at least half its pixels) moved by their mean change, whatever its other cells
//! read: one box of a face the segmenter drew over two, dragged 5.5 cm towards the aisle,
//! leaves the rest of the face where it was (`tests::a_box_dragged_far_under_a_merged_face_moved`).

use stackpick_schemas::FaceRect;

/// Pixels on a side of the cells a face's change is read over.
pub const CELL_PX: u32 = 8;

/// Least cells (each with at least half its pixels read in both frames) for a verdict on a
/// face.
pub const MIN_CELLS: usize = 4;

/// Standard errors a face's change must exceed to be a move. Some 40 faces a step and a
/// thousand steps a run ask for five true standard errors (under one in 10⁵ by chance); the
/// error measured on a step's cells is some 1.5 times too small (a RealSense-like sensor's
/// errors are shared beyond a 2 × 2 group of cells: a 30 × 20 cm face pushed 1.2 cm, over 20
/// pairs of frames, reads with a spread of 1.95 mm where its measured error is 1.31;
/// `tests::a_push_reads_true_and_its_error_is_measured`), so 6.5 of them are some 4.4 true
/// ones, short of the five.
/// Chosen on development seeds 35 and 31 (`bench twin --depth`, README "A box dragged towards
/// the aisle"): 5 left false alarms of faces 5.1–6.0 errors out, and no surprise the depth
/// check alone caught was under 7.8.
pub const SIGMAS: f64 = 6.5;

/// A pixel whose depth changed by more than this (m) shows another surface than before: what
/// stood behind a box that left, or a box that came in front (an edge that slid across a
/// step in depth); it is not read as the face's front moving.
pub const GONE_M: f64 = 0.05;

/// [`GONE_M`] in the readings' millimetres.
const GONE_MM: i64 = 50;

/// Least spread of one cell's change (mm): the reading's rounding to the millimetre.
const MIN_CELL_MM: f64 = 0.5;

/// A face seen moved in depth.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DepthMove {
    /// The face (as seen before the step).
    pub id: u32,
    /// Its change in depth (m; negative: towards the aisle).
    pub dz_m: f64,
    /// The standard error of that change (m).
    pub se_m: f64,
    /// Cells it was read over.
    pub cells: u32,
    /// With a change in depth under the gate: how far its face slid on the front plane (m),
    /// the two together a move ([`crate::combined_moves`]). None for a move in depth alone.
    #[serde(default)]
    pub across_m: Option<f64>,
}

impl DepthMove {
    /// Beyond `min_move_m` and [`SIGMAS`] standard errors: a move in depth alone.
    pub fn beyond(&self, min_move_m: f64) -> bool {
        self.dz_m.abs() > min_move_m.max(SIGMAS * self.se_m)
    }
}

/// Two depth images of one pose (mm, 0: no reading), `width` × `height`, row-major.
#[derive(Debug, Clone, Copy)]
pub struct DepthFrames<'a> {
    pub before: &'a [u16],
    pub after: &'a [u16],
    pub width: u32,
    pub height: u32,
}

/// A face's cells' changes (mm), and those of its whole 2 × 2 groups of cells.
struct FaceCells {
    id: u32,
    cells: Vec<f64>,
    groups: Vec<f64>,
    /// Cells come nearer by more than [`GONE_M`] (module doc).
    nearer: Vec<f64>,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// The mean of `v` less its lowest and highest 20 %.
fn trimmed_mean(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let k = v.len() / 5;
    let kept = &v[k..v.len() - k];
    kept.iter().sum::<f64>() / kept.len() as f64
}

/// The cells of [`CELL_PX`] in the pixel box `inner` (`[u0, v0, u1, v1)`), row by row: for
/// each with at least half its pixels read in both frames, outside `skip` and changed by no
/// more than [`GONE_M`], the mean change of those pixels (mm); the number of cells in a row;
/// and the changes of the cells with at least half their pixels come nearer by more than
/// [`GONE_M`] (mm; the median of each one's pixels read in both frames).
fn cells_of(
    f: &DepthFrames<'_>,
    inner: [u32; 4],
    skip: &[[f64; 4]],
) -> (Vec<Option<f64>>, usize, Vec<f64>) {
    let w = f.width as usize;
    let mut out = Vec::new();
    let mut nearer = Vec::new();
    let [u0, v0, u1, v1] = inner;
    let per_row = ((u1 - u0) / CELL_PX) as usize;
    let half = (CELL_PX * CELL_PX / 2) as usize;
    let mut all: Vec<f64> = Vec::with_capacity((CELL_PX * CELL_PX) as usize);
    let mut cv = v0;
    while cv + CELL_PX <= v1 {
        for i in 0..per_row as u32 {
            let cu = u0 + i * CELL_PX;
            let (mut sum, mut n) = (0i64, 0usize);
            let mut near_n = 0usize;
            all.clear();
            for v in cv..cv + CELL_PX {
                for u in cu..cu + CELL_PX {
                    let (pu, pv) = (f64::from(u) + 0.5, f64::from(v) + 0.5);
                    if skip
                        .iter()
                        .any(|s| pu >= s[0] && pu < s[2] && pv >= s[1] && pv < s[3])
                    {
                        continue;
                    }
                    let k = v as usize * w + u as usize;
                    let (a, b) = (f.before[k], f.after[k]);
                    if a == 0 || b == 0 {
                        continue;
                    }
                    let d = i64::from(b) - i64::from(a);
                    all.push(d as f64);
                    if d.abs() <= GONE_MM {
                        sum += d;
                        n += 1;
                    } else if d < 0 {
                        near_n += 1;
                    }
                }
            }
            out.push((n >= half).then(|| sum as f64 / n as f64));
            if near_n >= half {
                // The median of every pixel read: the mean of those past GONE_M alone would
                // be drawn past it by the noise they were chosen by.
                nearer.push(median(&mut all));
            }
        }
        cv += CELL_PX;
    }
    (out, per_row, nearer)
}

/// The means of the whole 2 × 2 groups of cells of a grid `per_row` wide (mm).
fn groups_of(cells: &[Option<f64>], per_row: usize) -> Vec<f64> {
    let rows = cells.len().checked_div(per_row).unwrap_or(0);
    let mut out = Vec::new();
    for r in (0..rows.saturating_sub(1)).step_by(2) {
        for c in (0..per_row.saturating_sub(1)).step_by(2) {
            let four = [
                cells[r * per_row + c],
                cells[r * per_row + c + 1],
                cells[(r + 1) * per_row + c],
                cells[(r + 1) * per_row + c + 1],
            ];
            if let [Some(a), Some(b), Some(c), Some(d)] = four {
                out.push((a + b + c + d) / 4.0);
            }
        }
    }
    out
}

/// The faces of `faces` (seen before the step through `cam`) whose front moved in depth
/// between the two depth images of `f` (module doc): [`depth_changes`] beyond `min_move_m`
/// and [`SIGMAS`] standard errors ([`DepthMove::beyond`]).
pub fn depth_moves(
    faces: &[FaceRect],
    cam: &stackpick_capture::Camera,
    f: DepthFrames<'_>,
    skip: &[[f64; 4]],
    inset_m: f64,
    min_move_m: f64,
) -> Vec<DepthMove> {
    depth_changes(faces, cam, f, skip, inset_m)
        .into_iter()
        .filter(|d| d.beyond(min_move_m))
        .collect()
}

/// Every face of `faces` (seen before the step through `cam`) read in both depth images of
/// `f`, with its change in depth less the frame's drift and that change's standard error
/// (module doc): read `inset_m` in from each edge (at most a quarter of the face's side), the
/// pixels inside the boxes of `skip` (pixel boxes `[u0, v0, u1, v1]`: the box pulled out)
/// left out. Faces with fewer than [`MIN_CELLS`] cells read are not in it. The two images
/// must be the frame's size (the node and replay check it).
pub fn depth_changes(
    faces: &[FaceRect],
    cam: &stackpick_capture::Camera,
    f: DepthFrames<'_>,
    skip: &[[f64; 4]],
    inset_m: f64,
) -> Vec<DepthMove> {
    let n = f.width as usize * f.height as usize;
    assert!(
        f.before.len() == n && f.after.len() == n,
        "depth images of {} and {} pixels for a {} × {} frame (the callers check their sizes)",
        f.before.len(),
        f.after.len(),
        f.width,
        f.height
    );
    let mut read: Vec<FaceCells> = Vec::new();
    for face in faces {
        let Some(px) = cam.px_box(face) else {
            continue;
        };
        if face.w <= 0.0 {
            continue;
        }
        let per_m = (px[2] - px[0]) / face.w;
        let side = (px[2] - px[0]).min(px[3] - px[1]);
        let inset = (inset_m * per_m).min(side / 4.0).max(1.0);
        let u0 = (px[0] + inset).max(0.0).ceil() as u32;
        let v0 = (px[1] + inset).max(0.0).ceil() as u32;
        let u1 = ((px[2] - inset).floor().max(0.0) as u32).min(f.width);
        let v1 = ((px[3] - inset).floor().max(0.0) as u32).min(f.height);
        if u1 <= u0 || v1 <= v0 {
            continue;
        }
        let (grid, per_row, nearer) = cells_of(&f, [u0, v0, u1, v1], skip);
        let groups = groups_of(&grid, per_row);
        let cells: Vec<f64> = grid.into_iter().flatten().collect();
        if cells.len() >= MIN_CELLS || nearer.len() >= MIN_CELLS {
            read.push(FaceCells {
                id: face.id,
                cells,
                groups,
                nearer,
            });
        }
    }
    // Faces come nearer by more than GONE_M are judged by those cells (module doc); the rest
    // as every face is.
    let (came, read): (Vec<FaceCells>, Vec<FaceCells>) =
        read.into_iter().partition(|r| r.nearer.len() >= MIN_CELLS);
    // The frame's drift: the median of the faces' changes (most boxes did not move; one
    // large face that moved must not shift it, as it would the median of every cell).
    let raw: Vec<f64> = read
        .iter()
        .map(|r| trimmed_mean(&mut r.cells.clone()))
        .collect();
    let drift = if raw.is_empty() {
        0.0
    } else {
        median(&mut raw.clone())
    };
    let changes: Vec<f64> = raw.iter().map(|c| c - drift).collect();
    // One cell's spread around its face's change (robust: 1.4826 × the median deviation),
    // and twice that of the 2 × 2 groups of cells: the two agree when neighbouring cells'
    // errors are apart, and the groups' is the larger where the sensor's errors are shared
    // between neighbours (a face's change then errs by more than its cells' spread says).
    let spread = |of: &dyn Fn(&FaceCells) -> &Vec<f64>| -> f64 {
        let mut dev: Vec<f64> = read
            .iter()
            .zip(&changes)
            .flat_map(|(r, c)| of(r).iter().map(move |x| (x - drift - c).abs()))
            .collect();
        if dev.is_empty() {
            0.0
        } else {
            1.4826 * median(&mut dev)
        }
    };
    let sd = spread(&|r| &r.cells)
        .max(2.0 * spread(&|r| &r.groups))
        .max(MIN_CELL_MM);
    let mut out: Vec<DepthMove> = Vec::with_capacity(came.len() + read.len());
    // A face come nearer: its nearer cells' mean change, with the error of a mean of that
    // many cells (each is beyond GONE_M, so beyond any gate of a few errors).
    out.extend(came.iter().map(|r| {
        let n = r.nearer.len();
        let dz_mm = r.nearer.iter().sum::<f64>() / n as f64 - drift;
        let se_mm = sd / (n as f64).sqrt();
        tracing::debug!(face = r.id, dz_mm, se_mm, cells = n, "depth: nearer");
        DepthMove {
            id: r.id,
            dz_m: dz_mm / 1e3,
            se_m: se_mm / 1e3,
            cells: n as u32,
            across_m: None,
        }
    }));
    // (Else a change is within ±GONE_M: no pixel beyond it is read.)
    out.extend(read.iter().zip(&changes).map(|(r, &dz_mm)| {
        let se_mm = sd / (r.cells.len() as f64).sqrt();
        tracing::debug!(face = r.id, dz_mm, se_mm, cells = r.cells.len(), "depth");
        DepthMove {
            id: r.id,
            dz_m: dz_mm / 1e3,
            se_m: se_mm / 1e3,
            cells: r.cells.len() as u32,
            across_m: None,
        }
    }));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::{rack_shelf, spec};
    use stackpick_capture::{Camera, DepthSensor, depth_reading, render_posed_depth};
    use stackpick_schemas::msg::BoxTilt;

    /// A gate of 1 mm: the push is judged by its errors alone.
    const DEPTH_M_OF_TEST: f64 = 0.001;

    /// [`depth_changes`] of `faces` between the sensor's readings (`seed`, frames 0 and 1) of
    /// two exact 1280 × 720 depth images, a centimetre in from each edge.
    fn read_pair(
        faces: &[FaceRect],
        cam: &Camera,
        (z0, z1): (&[f32], &[f32]),
        s: &DepthSensor,
        seed: u64,
    ) -> Vec<DepthMove> {
        let d0 = depth_reading(z0, 1280, 720, s, seed, 0);
        let d1 = depth_reading(z1, 1280, 720, s, seed, 1);
        let f = DepthFrames {
            before: &d0,
            after: &d1,
            width: 1280,
            height: 720,
        };
        depth_changes(faces, cam, f, &[], 0.01)
    }

    /// A 30 × 20 cm box pushed 1.2 cm back among three that stay, seen through the simulated
    /// RGB-D camera over 20 pairs of frames (each sensor draw its own). Without noise the
    /// check reads 12.0 mm; with a D415's noise its readings (all 20, not only those past the
    /// gate) centre on 12 mm, and their spread against the error the check measured on each
    /// pair is what `SIGMAS` allows for (printed: `cargo test --release -p stackpick-watch
    /// depth::tests -- --nocapture`).
    #[test]
    fn a_push_reads_true_and_its_error_is_measured() {
        let shelf = rack_shelf();
        let boxes = [
            spec(0, 0.2, 0.0, 0.4, 0.3),
            spec(1, 0.2, 0.3, 0.4, 0.3),
            spec(3, 1.8, 0.0, 0.3, 0.2),
            spec(4, 1.0, 0.5, 0.3, 0.3),
        ];
        let cam = Camera::facing(shelf.width, shelf.height, 1280, 720);
        let faces: Vec<FaceRect> = boxes
            .iter()
            .map(|b| FaceRect {
                id: b.id,
                x: b.x,
                y: b.y,
                w: b.w,
                h: b.h,
            })
            .collect();
        let pushed = [BoxTilt {
            id: 3,
            dz: 0.012,
            rotation: [0.0, 0.0, 0.0, 1.0],
        }];
        let z0 = render_posed_depth(&shelf, &boxes, &[], &cam, 7, true)
            .2
            .unwrap();
        let z1 = render_posed_depth(&shelf, &boxes, &pushed, &cam, 7, true)
            .2
            .unwrap();
        let read = |s: &DepthSensor, seed: u64| {
            read_pair(&faces, &cam, (&z0, &z1), s, seed)
                .into_iter()
                .find(|d| d.id == 3)
        };
        let exact = DepthSensor {
            rms_at_1m: 1e-9,
            dropout: 0.0,
            ..DepthSensor::default()
        };
        let d = read(&exact, 0).expect("the push read");
        assert!((d.dz_m - 0.012).abs() < 1e-4, "{d:?}");
        let noisy: Vec<DepthMove> = (0..20)
            .map(|seed| read(&DepthSensor::default(), seed).expect("the push read"))
            .collect();
        let past = noisy.iter().filter(|d| d.beyond(DEPTH_M_OF_TEST)).count();
        let n = noisy.len() as f64;
        let mean = noisy.iter().map(|d| d.dz_m).sum::<f64>() / n;
        let spread =
            (noisy.iter().map(|d| (d.dz_m - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let se = noisy.iter().map(|d| d.se_m).sum::<f64>() / n;
        eprintln!(
            "20 read ({past} past a 1 mm gate and {SIGMAS} errors): mean {:.2} mm, spread {:.2} \
             mm, measured error {:.2} mm (ratio {:.2})",
            mean * 1e3,
            spread * 1e3,
            se * 1e3,
            spread / se
        );
        assert!(
            (mean - 0.012).abs() < 3.0 * spread / n.sqrt(),
            "mean {mean}"
        );
        // The measured error is of the right size, and short by less than SIGMAS / 4: the gate
        // stays over four true errors.
        assert!(
            (0.7..SIGMAS / 4.0).contains(&(spread / se)),
            "{spread} vs {se}"
        );
    }

    /// Two boxes stacked, seen as one face (the segmenter drew one rectangle over both), and
    /// a box beside them with its own face: the upper box of the pair dragged 5.5 cm towards
    /// the aisle (its front 5.5 cm nearer: beyond `GONE_M`, so its pixels are not read as the
    /// face's own change), the box beside dragged 6 cm. The pair's face moved by its upper
    /// half's change though its lower half stays, the box beside by its own; seen unmoved
    /// nothing moved; and a box pushed 6 cm back (its pixels farther by more than `GONE_M`,
    /// what a box that left shows) is no nearer surface.
    #[test]
    fn a_box_dragged_far_under_a_merged_face_moved() {
        let shelf = rack_shelf();
        let boxes = [
            spec(0, 0.5, 0.0, 0.4, 0.3),
            spec(1, 0.5, 0.3, 0.4, 0.3),
            spec(2, 1.3, 0.0, 0.3, 0.3),
            spec(3, 1.9, 0.0, 0.4, 0.4),
        ];
        let cam = Camera::facing(shelf.width, shelf.height, 1280, 720);
        let face = |id, x, y, w, h| FaceRect { id, x, y, w, h };
        let faces = [
            face(10, 0.5, 0.0, 0.4, 0.6),
            face(2, 1.3, 0.0, 0.3, 0.3),
            face(3, 1.9, 0.0, 0.4, 0.4),
        ];
        let push = |id, dz| BoxTilt {
            id,
            dz,
            rotation: [0.0, 0.0, 0.0, 1.0],
        };
        let sensor = DepthSensor::default();
        let z0 = render_posed_depth(&shelf, &boxes, &[], &cam, 7, true)
            .2
            .unwrap();
        let read = |tilts: &[BoxTilt]| {
            let z1 = render_posed_depth(&shelf, &boxes, tilts, &cam, 7, true)
                .2
                .unwrap();
            read_pair(&faces, &cam, (&z0, &z1), &sensor, 3)
        };
        let of = |moves: &[DepthMove], id| moves.iter().find(|d| d.id == id).cloned();
        let dragged = read(&[push(1, -0.055), push(2, -0.06)]);
        let pair = of(&dragged, 10).expect("the pair's face read");
        assert!(pair.beyond(0.01), "{pair:?}");
        // Along the camera's axis, where the rays meet the box's front off its centre.
        assert!((pair.dz_m + 0.055).abs() < 0.01, "{pair:?}");
        let beside = of(&dragged, 2).expect("the box beside read");
        assert!(
            beside.beyond(0.01) && (beside.dz_m + 0.06).abs() < 0.01,
            "{beside:?}"
        );
        assert!(!of(&dragged, 3).expect("the still box read").beyond(0.01));
        let still = read(&[]);
        assert!(still.iter().all(|d| !d.beyond(0.01)), "{still:?}");
        let back = read(&[push(1, 0.06)]);
        assert!(back.iter().all(|d| !d.beyond(0.01)), "{back:?}");
    }
}
