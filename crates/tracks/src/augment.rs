//! Dihedral augmentation of (frame, flow) pairs: the eight symmetries of the square (flips and
//! quarter turns) applied to a top-down frame and, consistently, to the flow of its query
//! grid. A top-down table has no preferred direction, so a rearrangement seen mirrored or
//! turned is another plausible rearrangement: with 20 human videos per task (the paper's
//! budget), the eight views are what lets a flow generator learn "which object moves where"
//! instead of memorising the videos.
//!
//! A symmetry is a transpose (swap the two axes) followed by optional flips of each axis. On
//! pixel or cell indices `(col, row)` of an `S`-sided square: transpose `(c, r) → (r, c)`,
//! flip-x `c → S − 1 − c`, flip-y `r → S − 1 − r`; on a displacement `(dx, dy)` the same
//! without the offset.
//!
//! [`GridShift`] is the other augmentation: the whole scene moved by whole grid cells, applied
//! to a per-cell feature grid (an encoder's patch grid laid on the query grid) and to the flow
//! of its query points. It keeps what a motion *is* (a turn in place is the same turn
//! anywhere) and moves where it happens, so it suits rearrangements that are relative to the
//! object, not ones that bring an object to a fixed place on the table.

use crate::flow::Flow;

/// One of the eight symmetries of the square.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Dihedral {
    /// Swap the two axes first.
    pub transpose: bool,
    /// Then mirror the columns.
    pub flip_x: bool,
    /// Then mirror the rows.
    pub flip_y: bool,
}

impl Dihedral {
    /// Leaves everything in place.
    pub const IDENTITY: Dihedral = Dihedral {
        transpose: false,
        flip_x: false,
        flip_y: false,
    };

    /// All eight, the identity first.
    pub fn all() -> [Dihedral; 8] {
        let mut out = [Self::IDENTITY; 8];
        for (i, d) in out.iter_mut().enumerate() {
            *d = Dihedral {
                transpose: i & 4 != 0,
                flip_x: i & 1 != 0,
                flip_y: i & 2 != 0,
            };
        }
        out
    }

    /// A short stable name (`t0x1y0`), for cache keys.
    pub fn name(&self) -> String {
        format!(
            "t{}x{}y{}",
            u8::from(self.transpose),
            u8::from(self.flip_x),
            u8::from(self.flip_y)
        )
    }

    /// Where index `(col, row)` of an `side`-sided square goes.
    pub fn map_index(&self, col: usize, row: usize, side: usize) -> (usize, usize) {
        let (mut c, mut r) = if self.transpose {
            (row, col)
        } else {
            (col, row)
        };
        if self.flip_x {
            c = side - 1 - c;
        }
        if self.flip_y {
            r = side - 1 - r;
        }
        (c, r)
    }

    /// The image of a displacement `[dx, dy]`.
    pub fn map_vector(&self, d: [f32; 2]) -> [f32; 2] {
        let [mut x, mut y] = if self.transpose { [d[1], d[0]] } else { d };
        if self.flip_x {
            x = -x;
        }
        if self.flip_y {
            y = -y;
        }
        [x, y]
    }

    /// The transformed copy of a square RGB frame (`side`×`side`×3, row-major).
    pub fn apply_rgb(&self, rgb: &[u8], side: usize) -> Vec<u8> {
        let mut out = vec![0u8; rgb.len()];
        for row in 0..side {
            for col in 0..side {
                let (c, r) = self.map_index(col, row, side);
                let (src, dst) = ((row * side + col) * 3, (r * side + c) * 3);
                if let (Some(s), Some(d)) = (rgb.get(src..src + 3), out.get_mut(dst..dst + 3)) {
                    d.copy_from_slice(s);
                }
            }
        }
        out
    }

    /// The flow of the transformed frame's `grid`×`grid` query grid (row-major points, as
    /// [`crate::grid_queries`]): point `p` moves to the mapped cell and its deltas are
    /// mapped. `None` when the flow's point count is not `grid²`.
    pub fn apply_flow(&self, flow: &Flow, grid: usize) -> Option<Flow> {
        if flow.points != grid * grid || flow.dxy.len() != flow.steps * flow.points {
            return None;
        }
        let mut dxy = vec![[0.0f32; 2]; flow.dxy.len()];
        let mut visible = vec![true; flow.visible.len()];
        for step in 0..flow.steps {
            for p in 0..flow.points {
                let (c, r) = self.map_index(p % grid, p / grid, grid);
                let to = step * flow.points + r * grid + c;
                dxy[to] = self.map_vector(flow.dxy[step * flow.points + p]);
                if !visible.is_empty() {
                    visible[to] = flow.step_visible(step, p);
                }
            }
        }
        Some(Flow {
            steps: flow.steps,
            points: flow.points,
            dxy,
            visible,
        })
    }
}

/// The scene moved by `(dx, dy)` whole cells of a square grid: cell `(c, r)` of the result
/// shows cell `(c − dx, r − dy)` of the original. What comes in from beyond the edge repeats
/// the edge cell (a table continues past the frame), and its query points are not tracked
/// (their flow is zero and marked unseen, so a masked loss ignores them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct GridShift {
    /// Cells to the right (negative: left).
    pub dx: i32,
    /// Cells down (negative: up).
    pub dy: i32,
}

impl GridShift {
    /// Leaves everything in place.
    pub const NONE: GridShift = GridShift { dx: 0, dy: 0 };

    /// Every shift of at most `reach` cells on each axis, `(2·reach + 1)²` of them, no shift
    /// first.
    pub fn within(reach: usize) -> Vec<GridShift> {
        let r = reach as i32;
        let mut out = vec![Self::NONE];
        for dy in -r..=r {
            for dx in -r..=r {
                if (dx, dy) != (0, 0) {
                    out.push(GridShift { dx, dy });
                }
            }
        }
        out
    }

    /// The cell of the original that cell `(col, row)` of the shifted grid shows, and whether
    /// it lies inside (else the nearest edge cell is returned).
    fn source(&self, col: usize, row: usize, side: usize) -> (usize, usize, bool) {
        let last = side as i64 - 1;
        let (c, r) = (col as i64 - self.dx as i64, row as i64 - self.dy as i64);
        let inside = (0..=last).contains(&c) && (0..=last).contains(&r);
        (c.clamp(0, last) as usize, r.clamp(0, last) as usize, inside)
    }

    /// The shifted copy of a `side`×`side` grid of `channels` values per cell (row-major,
    /// channels last), or `None` when `cells` does not have that shape.
    pub fn apply_cells(&self, cells: &[f32], side: usize, channels: usize) -> Option<Vec<f32>> {
        if cells.len() != side * side * channels {
            return None;
        }
        let mut out = Vec::with_capacity(cells.len());
        for row in 0..side {
            for col in 0..side {
                let (c, r, _) = self.source(col, row, side);
                let at = (r * side + c) * channels;
                out.extend_from_slice(&cells[at..at + channels]);
            }
        }
        Some(out)
    }

    /// The flow of the shifted grid's `grid`×`grid` query points (each carries the flow of the
    /// point it now shows; points from beyond the edge are still and unseen), or `None` when
    /// the flow is not of that grid.
    pub fn apply_flow(&self, flow: &Flow, grid: usize) -> Option<Flow> {
        if flow.points != grid * grid || flow.dxy.len() != flow.steps * flow.points {
            return None;
        }
        let mut dxy = vec![[0.0f32; 2]; flow.dxy.len()];
        let mut visible = vec![false; flow.dxy.len()];
        for step in 0..flow.steps {
            for p in 0..flow.points {
                let (c, r, inside) = self.source(p % grid, p / grid, grid);
                if !inside {
                    continue;
                }
                let (from, to) = (step * flow.points + r * grid + c, step * flow.points + p);
                dxy[to] = flow.dxy[from];
                visible[to] = flow.step_visible(step, r * grid + c);
            }
        }
        Some(Flow {
            steps: flow.steps,
            points: flow.points,
            dxy,
            visible,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shift_moves_cells_and_flow_together_and_hides_what_comes_in() {
        // A 3×3 grid, one channel holding each cell's index; the point at (0, 1) moves (2, 5)
        // in one step and the one at (2, 2) is unseen.
        let cells: Vec<f32> = (0..9).map(|i| i as f32).collect();
        let mut dxy = vec![[0.0f32; 2]; 9];
        dxy[3] = [2.0, 5.0];
        let mut visible = vec![true; 9];
        visible[8] = false;
        let flow = Flow {
            steps: 1,
            points: 9,
            dxy,
            visible,
        };
        let right_up = GridShift { dx: 1, dy: -1 };
        // Cell (c, r) shows (c − 1, r + 1), clamped to the edge.
        assert_eq!(
            right_up.apply_cells(&cells, 3, 1).expect("3×3"),
            vec![3.0, 3.0, 4.0, 6.0, 6.0, 7.0, 6.0, 6.0, 7.0]
        );
        let f = right_up.apply_flow(&flow, 3).expect("9 points");
        // The mover, at (0, 1), now sits at (1, 0).
        assert_eq!(f.dxy[1], [2.0, 5.0]);
        assert_eq!(f.dxy.iter().filter(|d| **d != [0.0, 0.0]).count(), 1);
        // Inside: (1, 0) ← (0, 1), (2, 0) ← (1, 1), (1, 1) ← (0, 2), (2, 1) ← (1, 2); the
        // rest came from beyond the edge. (2, 2) itself leaves the grid.
        let seen: Vec<usize> = (0..9).filter(|&p| f.visible[p]).collect();
        assert_eq!(seen, vec![1, 2, 4, 5]);
        // No shift is the identity; a wrong shape is refused.
        assert_eq!(
            GridShift::NONE.apply_cells(&cells, 3, 1),
            Some(cells.clone())
        );
        let same = GridShift::NONE.apply_flow(&flow, 3).expect("shape");
        assert_eq!(
            (same.dxy, same.visible),
            (flow.dxy.clone(), flow.visible.clone())
        );
        assert!(right_up.apply_cells(&cells, 2, 1).is_none());
        assert!(right_up.apply_flow(&flow, 4).is_none());
        // Reach 1: nine shifts, no shift first, all distinct.
        let all = GridShift::within(1);
        assert_eq!(all.len(), 9);
        assert_eq!(all[0], GridShift::NONE);
        assert_eq!(
            all.iter().collect::<std::collections::HashSet<_>>().len(),
            9
        );
    }

    #[test]
    fn eight_distinct_symmetries_that_preserve_the_square() {
        let all = Dihedral::all();
        assert_eq!(all[0], Dihedral::IDENTITY);
        let images: std::collections::HashSet<_> =
            all.iter().map(|d| d.map_index(1, 0, 3)).collect();
        // (1, 0) is an edge midpoint: its orbit has 4 points; a generic point has 8.
        assert_eq!(images.len(), 4);
        let generic: std::collections::HashSet<_> =
            all.iter().map(|d| d.map_index(1, 0, 4)).collect();
        assert_eq!(generic.len(), 8);
    }

    #[test]
    fn frame_and_flow_transform_consistently() {
        // A 4-px frame whose pixel (col 3, row 1) is lit; a 4×4 grid (cell = pixel here)
        // whose point at (3, 1) moves (+1, +2) in one step.
        let side = 4;
        let mut rgb = vec![0u8; side * side * 3];
        rgb[(side + 3) * 3] = 255;
        let mut dxy = vec![[0.0f32; 2]; 16];
        dxy[side + 3] = [1.0, 2.0];
        let mut visible = vec![true; 16];
        visible[side + 3] = false;
        let flow = Flow {
            steps: 1,
            points: 16,
            dxy,
            visible,
        };
        for d in Dihedral::all() {
            let img = d.apply_rgb(&rgb, side);
            let f = d.apply_flow(&flow, side).expect("16 points on a 4×4 grid");
            let lit = img
                .chunks_exact(3)
                .position(|px| px[0] == 255)
                .expect("lit");
            let moving = f.dxy.iter().position(|v| v != &[0.0, 0.0]).expect("moves");
            assert_eq!(
                lit, moving,
                "{d:?}: the lit pixel and the moving point coincide"
            );
            assert_eq!(
                f.visible.iter().position(|v| !v),
                Some(moving),
                "{d:?}: visibility travels with its point"
            );
            let v = f.dxy[moving];
            assert_eq!(v[0].abs() + v[1].abs(), 3.0, "{d:?}: length kept");
            assert_eq!(
                v[0].abs() == 2.0,
                d.transpose,
                "{d:?}: the axes swap only under a transpose"
            );
        }
        // Flip-x: (3, 1) → (0, 1), (1, 2) → (−1, 2).
        let fx = Dihedral {
            flip_x: true,
            ..Dihedral::IDENTITY
        };
        let f = fx.apply_flow(&flow, side).expect("shape");
        assert_eq!(f.dxy[side], [-1.0, 2.0]);
        assert!(fx.apply_flow(&flow, 5).is_none());
    }
}
