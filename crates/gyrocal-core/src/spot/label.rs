//! One-pass labelling: thresholding into runs, 8-connected union-find over the runs.
//!
//! Each row is scanned in blocks of 64 pixels (tiles are aligned to blocks). A block with no
//! pixel above the tile's threshold (the common case: a vectorised saturating subtraction and
//! OR over 64 pixels, then one branch) is skipped; otherwise a bit mask of the above-threshold pixels is built without branches and its
//! runs are read off with `trailing_zeros`. Each run is appended to the caller's run storage and
//! joined (union-find with path halving, the smaller index becoming the root) to the runs of the
//! row above that it touches, diagonals included. After the pass the parents are flattened in one
//! forward sweep (a parent always has a smaller index) and every component's runs are chained
//! in raster order from its root.

use super::SpotError;
use super::background::{MAX_TILES_PER_AXIS, Tiling};
use super::image::{BLOCK, Pixels};

/// End of a chain, and "no parent yet".
pub(crate) const NONE: u32 = u32::MAX;

/// One run of above-threshold pixels in a row: the detector's working storage, provided by the
/// caller as a slice (`[Run::EMPTY; N]`, or a `Vec` with `alloc`). Its length bounds the number
/// of runs in an image; an image needing more fails with [`SpotError::TooManyRuns`]. A spot
/// takes one run per row it covers, an isolated noise pixel above the threshold one; 4096 runs
/// (80 KiB) are ample for a few spots in a clean image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Run {
    pub(crate) y: u32,
    pub(crate) x0: u32,
    /// One past the last pixel.
    pub(crate) x1: u32,
    pub(crate) parent: u32,
    pub(crate) next: u32,
}

impl Run {
    /// An unused slot, to fill the storage with.
    pub const EMPTY: Run = Run {
        y: 0,
        x0: 0,
        x1: 0,
        parent: NONE,
        next: NONE,
    };
}

impl Default for Run {
    fn default() -> Self {
        Run::EMPTY
    }
}

#[inline]
fn find(runs: &mut [Run], mut i: usize) -> usize {
    loop {
        let p = runs[i].parent as usize;
        if p == i {
            return i;
        }
        let gp = runs[p].parent;
        runs[i].parent = gp;
        i = gp as usize;
    }
}

#[inline]
fn union(runs: &mut [Run], a: usize, b: usize) {
    let (ra, rb) = (find(runs, a), find(runs, b));
    if ra != rb {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        runs[hi].parent = lo as u32;
    }
}

#[inline]
fn push(runs: &mut [Run], n: &mut usize, y: usize, x0: usize, x1: usize) -> Result<(), SpotError> {
    if *n >= runs.len() || *n >= NONE as usize {
        return Err(SpotError::TooManyRuns {
            capacity: runs.len(),
            row: y,
        });
    }
    runs[*n] = Run {
        y: y as u32,
        x0: x0 as u32,
        x1: x1 as u32,
        parent: *n as u32,
        next: NONE,
    };
    *n += 1;
    Ok(())
}

/// Labels the image into `runs`; returns the number of runs used. On return every run's
/// `parent` is its component's root (the component's first run in raster order) and the runs
/// of a component are chained through `next` from the root.
pub(crate) fn label<P: Pixels>(
    px: P,
    width: usize,
    height: usize,
    stride: usize,
    tiles: &Tiling,
    runs: &mut [Run],
) -> Result<usize, SpotError> {
    let mut n = 0usize;
    let (mut prev_start, mut prev_end) = (0usize, 0usize);
    let mut tile_row = 0usize;
    for y in 0..height {
        while tile_row + 1 < tiles.ty && y >= tiles.yb[tile_row + 1] as usize {
            tile_row += 1;
        }
        let base = y * stride;
        let row_start = n;
        let mut in_run = false;
        let mut start = 0usize;
        // This row's threshold in each tile; neighbouring tiles with the same one are scanned
        // as one stretch (tiles are whole blocks wide, so the blocks are the same).
        let mut thr_row = [0u16; MAX_TILES_PER_AXIS];
        for (tc, t) in thr_row.iter_mut().enumerate().take(tiles.tx) {
            *t = tiles.threshold_at(tile_row, tc, y);
        }
        let mut tc = 0;
        while tc < tiles.tx {
            let thr = thr_row[tc];
            let mut next = tc + 1;
            while next < tiles.tx && thr_row[next] == thr {
                next += 1;
            }
            let (s, e) = (tiles.xb[tc] as usize, tiles.xb[next] as usize);
            tc = next;
            let mut x = s;
            while x < e {
                // The fast path: skip the blocks with no pixel above the threshold.
                if !in_run {
                    x = px.skip_quiet(base + x, base + e, thr) - base;
                    if x >= e {
                        break;
                    }
                }
                let end = (x + BLOCK).min(e);
                let len = (end - x) as u32;
                let m = px.mask_above(base + x, end - x, thr);
                let mut i = 0u32;
                while i < len {
                    let rest = m >> i;
                    if in_run {
                        i += (!rest).trailing_zeros().min(len - i);
                        if i < len {
                            push(runs, &mut n, y, start, x + i as usize)?;
                            in_run = false;
                        }
                    } else {
                        i += rest.trailing_zeros().min(len - i);
                        if i < len {
                            start = x + i as usize;
                            in_run = true;
                        }
                    }
                }
                x = end;
            }
        }
        if in_run {
            push(runs, &mut n, y, start, width)?;
        }
        // Join with the touching runs of the row above (8-connectivity: a run of the row above
        // touches [x0, x1) if it overlaps [x0 - 1, x1 + 1)).
        if prev_end > prev_start && n > row_start {
            let mut p = prev_start;
            for c in row_start..n {
                let (cx0, cx1) = (runs[c].x0, runs[c].x1);
                while p < prev_end && runs[p].x1 < cx0 {
                    p += 1;
                }
                let mut q = p;
                while q < prev_end && runs[q].x0 <= cx1 {
                    union(runs, c, q);
                    q += 1;
                }
            }
        }
        prev_start = row_start;
        prev_end = n;
    }
    // Flatten: parents have smaller indices, so one forward sweep suffices.
    for i in 0..n {
        let p = runs[i].parent as usize;
        runs[i].parent = runs[p].parent;
    }
    // Chain each component in raster order after its root.
    for i in (0..n).rev() {
        let r = runs[i].parent as usize;
        if r != i {
            runs[i].next = runs[r].next;
            runs[r].next = i as u32;
        }
    }
    Ok(n)
}

/// The runs of one component, in raster order.
pub(crate) struct Chain<'a> {
    pub(crate) runs: &'a [Run],
    pub(crate) cur: u32,
}

impl Iterator for Chain<'_> {
    type Item = Run;
    #[inline]
    fn next(&mut self) -> Option<Run> {
        if self.cur == NONE {
            return None;
        }
        let r = *self.runs.get(self.cur as usize)?;
        self.cur = r.next;
        Some(r)
    }
}

/// Area (pixels) and inclusive bounding box `(x_min, y_min, x_max, y_max)` of the component
/// rooted at `root`.
pub(crate) fn geometry(runs: &[Run], root: usize) -> (u32, [u32; 4]) {
    let mut area = 0u32;
    let mut b = [u32::MAX, u32::MAX, 0, 0];
    for r in (Chain {
        runs,
        cur: root as u32,
    }) {
        area = area.saturating_add(r.x1 - r.x0);
        b[0] = b[0].min(r.x0);
        b[1] = b[1].min(r.y);
        b[2] = b[2].max(r.x1 - 1);
        b[3] = b[3].max(r.y);
    }
    (area, b)
}

/// Chebyshev gap (pixels) between a run and a bounding box; 0 when they overlap.
#[inline]
pub(crate) fn gap(r: &Run, b: &[u32; 4]) -> u32 {
    let gx = b[0].saturating_sub(r.x1 - 1).max(r.x0.saturating_sub(b[2]));
    let gy = b[1].saturating_sub(r.y).max(r.y.saturating_sub(b[3]));
    gx.max(gy)
}

/// Index of the first run on row `y` or later.
#[inline]
pub(crate) fn first_run_at_row(runs: &[Run], y: u32) -> usize {
    runs.partition_point(|r| r.y < y)
}
