//! Data for the Dynamics-DP baseline (Wu et al. 2025; paper §5, "Baselines"): the transitions
//! a dynamics model learns from robot play, the inputs and targets of that model, and the
//! region of start states the expert demos cover.
//!
//! This is the **state-based** variant of the baseline: its state is the `sim.objects` vector
//! (every object's kind, pose, hidden and held flags, [`OBJECT_SLOTS`] × [`OBJECT_VALUES`]),
//! which the simulator knows exactly and a real lab would have to estimate (pose trackers,
//! fiducial markers). The paper's authors used a visual dynamics model; with ground-truth
//! states this baseline is, if anything, advantaged.
//!
//! - [`ObjectState`]: one `sim.objects` row as typed slots.
//! - [`play_transitions`]: (state before, primitive, state after) for every primitive of a
//!   robot-play dataset (one `play.primitive_index` segment each).
//! - [`features`], [`targets`], [`apply_prediction`]: the network's inputs for a state and a
//!   primitive (per slot, per ordered pair of slots, and the primitive's own), its training
//!   targets, and how a prediction becomes the next state (what the planner rolls out).
//! - [`DemoRegion`]: the ID demos' start states per instruction, with a cost that measures
//!   how far a state lies from them (a soft nearest-neighbour distance; what the planner
//!   minimises) and a threshold below which a state is as typical as a demo start.
//!
//! No neural network here (this crate does not depend on burn): the model lives in
//! `reset_models::dynamics`, training and planning in `reset_policy::dynamics_dp`.

use crate::{GenError, Result, OBJECT_SLOTS, OBJECT_VALUES};
use reset_dataset::{Column, LeRobotDataset};
use reset_sim::geometry::wrap_angle;
use reset_sim::scene::GRASP_MARGIN;
use reset_sim::{ObjectKind, PrimitiveClass, Scene};
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::path::{Path, PathBuf};

/// Kinds of object (length of the one-hot kind feature).
pub const KINDS: usize = ObjectKind::ALL.len();
/// Features per slot, see [`features`].
pub const SLOT_FEATURES: usize = KINDS + 6 + 8 + 3 + 2 + 2 + 1;
/// Features per ordered pair of slots (receiver i, sender j), see [`features`].
pub const PAIR_FEATURES: usize = 5;
/// Features of the primitive itself, see [`features`].
pub const PRIM_FEATURES: usize = 3 + 4 + 2 + 1 + 1;
/// Predicted values per slot: Δx, Δy (m), sin Δθ, cos Δθ, hidden afterwards (0/1; the model
/// predicts a logit). Held is not predicted: every primitive ends with the gripper open.
pub const TARGETS: usize = 5;

/// One `sim.objects` row: per slot `[kind id or −1, x, y, θ, hidden, held]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectState {
    pub slots: Vec<[f32; OBJECT_VALUES]>,
}

impl ObjectState {
    /// Parse a row of [`OBJECT_SLOTS`] × [`OBJECT_VALUES`] values; `what` names the source in
    /// the error (non-finite values, unknown kinds, wrong length).
    pub fn from_row(row: &[f32], what: &str) -> Result<Self> {
        if row.len() != OBJECT_SLOTS * OBJECT_VALUES {
            return Err(GenError::Invalid(format!(
                "{what}: object state has {} values, expected {} ({OBJECT_SLOTS} slots × {OBJECT_VALUES})",
                row.len(),
                OBJECT_SLOTS * OBJECT_VALUES
            )));
        }
        let mut slots = Vec::with_capacity(OBJECT_SLOTS);
        for (i, c) in row.chunks_exact(OBJECT_VALUES).enumerate() {
            if c.iter().any(|v| !v.is_finite()) {
                return Err(GenError::Invalid(format!(
                    "{what}: slot {i} has a non-finite value"
                )));
            }
            let k = c[0];
            if k != -1.0 && !(k >= 0.0 && (k as usize) < KINDS && k.fract() == 0.0) {
                return Err(GenError::Invalid(format!(
                    "{what}: slot {i} has kind id {k}, expected −1 or 0..{KINDS}"
                )));
            }
            let mut s = [0.0; OBJECT_VALUES];
            s.copy_from_slice(c);
            slots.push(s);
        }
        Ok(Self { slots })
    }

    /// The state of a live scene (what `sim.objects` records for it).
    pub fn of_scene(scene: &Scene) -> Self {
        let row = crate::object_state_row(scene);
        let slots = row
            .chunks_exact(OBJECT_VALUES)
            .map(|c| {
                let mut s = [0.0; OBJECT_VALUES];
                s.copy_from_slice(c);
                s
            })
            .collect();
        Self { slots }
    }

    /// The kind in slot `i` (`None`: empty slot).
    pub fn kind(&self, i: usize) -> Option<ObjectKind> {
        let k = self.slots.get(i)?[0];
        (k >= 0.0).then(|| ObjectKind::ALL.get(k as usize).copied())?
    }

    /// One past the last occupied slot (scenes fill slots from the front).
    pub fn used_slots(&self) -> usize {
        self.slots
            .iter()
            .rposition(|s| s[0] >= 0.0)
            .map_or(0, |i| i + 1)
    }

    /// Back to the flat `sim.objects` layout.
    pub fn to_row(&self) -> Vec<f32> {
        self.slots.iter().flatten().copied().collect()
    }
}

/// One primitive of robot play: the object state when it started and after it finished.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Transition {
    pub episode: usize,
    /// The primitive's frames; `frames.end` is the frame whose observation is `after`.
    pub frames: Range<usize>,
    pub before: ObjectState,
    pub class: PrimitiveClass,
    /// `[start x, start y, end x, end y, angle]` ([`reset_sim::Primitive::params`]).
    pub params: [f32; 5],
    pub after: ObjectState,
}

fn missing(ds: &LeRobotDataset, episode: usize, key: &str) -> GenError {
    GenError::Invalid(format!(
        "{}: episode {episode} has no usable `{key}` column (a robot-play dataset with the \
         `sim.objects` state is needed; regenerate it with `reset-il data gen`)",
        ds.root().display()
    ))
}

/// Every completed primitive of a robot-play dataset as a transition. A primitive is a
/// maximal run of frames with one `play.primitive_index` ≥ 0; its state before is the
/// observation of its first frame, its state after the observation of the frame that follows
/// it (a primitive cut off by the end of its episode has none and is skipped).
pub fn play_transitions(ds: &LeRobotDataset) -> Result<Vec<Transition>> {
    let mut out = Vec::new();
    let width = OBJECT_SLOTS * OBJECT_VALUES;
    for episode in 0..ds.num_episodes() {
        let rows = ds.episode(episode)?;
        let Some(Column::F32 {
            width: w,
            data: objects,
        }) = rows.get("sim.objects")
        else {
            return Err(missing(ds, episode, "sim.objects"));
        };
        if *w != width {
            return Err(missing(ds, episode, "sim.objects"));
        }
        let Some(Column::I64 { data: index, .. }) = rows.get("play.primitive_index") else {
            return Err(missing(ds, episode, "play.primitive_index"));
        };
        let Some(Column::I64 { data: class, .. }) = rows.get("play.primitive_class") else {
            return Err(missing(ds, episode, "play.primitive_class"));
        };
        let Some(Column::F32 {
            width: 5,
            data: params,
        }) = rows.get("play.primitive_params")
        else {
            return Err(missing(ds, episode, "play.primitive_params"));
        };
        let n = index.len();
        if objects.len() != n * width || class.len() != n || params.len() != n * 5 {
            return Err(GenError::Invalid(format!(
                "{}: episode {episode}: play columns have different lengths",
                ds.root().display()
            )));
        }
        let what = |f: usize| format!("{} episode {episode} frame {f}", ds.root().display());
        let mut i = 0;
        while i < n {
            let p = index[i];
            let start = i;
            while i < n && index[i] == p {
                i += 1;
            }
            if p < 0 || i >= n {
                continue;
            }
            let Some(c) = usize::try_from(class[start])
                .ok()
                .and_then(|c| PrimitiveClass::ALL.get(c).copied())
            else {
                continue;
            };
            let mut prm = [0.0; 5];
            prm.copy_from_slice(&params[start * 5..start * 5 + 5]);
            if prm.iter().any(|v| !v.is_finite()) {
                continue;
            }
            out.push(Transition {
                episode,
                frames: start..i,
                before: ObjectState::from_row(
                    &objects[start * width..(start + 1) * width],
                    &what(start),
                )?,
                class: c,
                params: prm,
                after: ObjectState::from_row(&objects[i * width..(i + 1) * width], &what(i))?,
            });
        }
    }
    Ok(out)
}

/// Open a robot-play dataset and extract its transitions (see [`play_transitions`]).
pub fn open_play_transitions(dir: &Path) -> Result<Vec<Transition>> {
    let ds = LeRobotDataset::open(dir)?;
    play_transitions(&ds)
}

/// Number of symmetries of the workspace used by [`transform_transition`].
pub const SYMMETRIES: usize = 8;

/// Symmetry `g` of the square workspace (centred on the origin) applied to a point: a mirror
/// in the x axis when `g ≥ 4`, then `g mod 4` quarter turns.
pub fn transform_point(g: usize, x: f32, y: f32) -> (f32, f32) {
    let (x, y) = if g % SYMMETRIES >= 4 { (x, -y) } else { (x, y) };
    match g % 4 {
        0 => (x, y),
        1 => (-y, x),
        2 => (-x, -y),
        _ => (y, -x),
    }
}

/// Symmetry `g` applied to a heading.
pub fn transform_heading(g: usize, theta: f32) -> f32 {
    let t = if g % SYMMETRIES >= 4 { -theta } else { theta };
    wrap_angle(t + (g % 4) as f32 * std::f32::consts::FRAC_PI_2)
}

/// Symmetry `g` applied to an object state.
pub fn transform_state(g: usize, state: &ObjectState) -> ObjectState {
    let mut out = state.clone();
    for s in out.slots.iter_mut().filter(|s| s[0] >= 0.0) {
        (s[1], s[2]) = transform_point(g, s[1], s[2]);
        s[3] = transform_heading(g, s[3]);
    }
    out
}

/// Symmetry `g` applied to primitive parameters (pick-place's heading is absolute and turns
/// with the scene; a rotation's turn only changes sign in a mirror).
pub fn transform_params(g: usize, class: PrimitiveClass, p: [f32; 5]) -> [f32; 5] {
    let (sx, sy) = transform_point(g, p[0], p[1]);
    let (ex, ey) = transform_point(g, p[2], p[3]);
    let angle = match class {
        PrimitiveClass::PickPlace => transform_heading(g, p[4]),
        PrimitiveClass::Rotate if g % SYMMETRIES >= 4 => -p[4],
        _ => p[4],
    };
    [sx, sy, ex, ey, angle]
}

/// A play transition mapped by symmetry `g` of the workspace. The table is a square centred
/// on the origin, within the robot's reach everywhere; friction has no preferred direction
/// and every footprint is mirror-symmetric, so the image of a transition is another valid one
/// (only the hand's approach from its previous pose differs). This multiplies the scarce
/// play transitions by [`SYMMETRIES`].
pub fn transform_transition(g: usize, t: &Transition) -> Transition {
    Transition {
        episode: t.episode,
        frames: t.frames.clone(),
        before: transform_state(g, &t.before),
        class: t.class,
        params: transform_params(g, t.class, t.params),
        after: transform_state(g, &t.after),
    }
}

/// The network inputs of one (state, primitive) pair over its first `slots` slots.
#[derive(Debug, Clone, PartialEq)]
pub struct Features {
    pub slots: usize,
    /// `[slots, SLOT_FEATURES]`, row-major.
    pub slot: Vec<f32>,
    /// `[slots (receiver i), slots (sender j), PAIR_FEATURES]`.
    pub pair: Vec<f32>,
    /// `[PRIM_FEATURES]`.
    pub prim: Vec<f32>,
    /// `[slots]`: 1 for an occupied slot, 0 for an empty one.
    pub mask: Vec<f32>,
}

/// Whether the world point `(px, py)` lies on the footprint of slot `s` grown by `margin`.
fn on_slot(s: &[f32; OBJECT_VALUES], kind: ObjectKind, px: f32, py: f32, margin: f32) -> bool {
    let (c, sn) = (s[3].cos(), s[3].sin());
    let (dx, dy) = (px - s[1], py - s[2]);
    let (lx, ly) = (c * dx + sn * dy, -sn * dx + c * dy);
    kind.spec().shape.contains_local(lx, ly, margin)
}

/// The slot a primitive of `class` starting at `(px, py)` acts on, as the simulator picks it:
/// the visible physical object on top there (a grasp reaches 1 cm past a footprint, a press
/// does not). Stacking order is not in the state, so "on top" is
/// approximated by the drawing layer; between objects of one layer (a plate stacked on a
/// plate), the one with a hidden object on it is the covered one, so the other is on top;
/// remaining ties go to the later slot.
pub fn acted_on(
    state: &ObjectState,
    class: PrimitiveClass,
    px: f32,
    py: f32,
    slots: usize,
) -> Option<usize> {
    let margin = match class {
        PrimitiveClass::PickPlace => GRASP_MARGIN,
        _ => 0.0,
    };
    let covers_hidden =
        |i: usize, kind: ObjectKind| {
            let s = &state.slots[i];
            state.slots.iter().enumerate().take(slots).any(|(j, o)| {
                j != i && o[0] >= 0.0 && o[4] > 0.5 && on_slot(s, kind, o[1], o[2], 0.0)
            })
        };
    let mut best: Option<(usize, u16)> = None;
    for (i, s) in state.slots.iter().enumerate().take(slots) {
        let Some(kind) = state.kind(i) else { continue };
        let spec = kind.spec();
        if !spec.physical || s[4] > 0.5 || !on_slot(s, kind, px, py, margin) {
            continue;
        }
        let rank = 2 * spec.layer as u16 + u16::from(!covers_hidden(i, kind));
        if best.is_none_or(|(_, r)| rank >= r) {
            best = Some((i, rank));
        }
    }
    best.map(|(i, _)| i)
}

fn spec_layer(kind: ObjectKind) -> u8 {
    kind.spec().layer
}

/// Inputs for `state` under primitive `class`/`params`, over the first `slots` slots
/// (`slots` ≥ [`ObjectState::used_slots`] keeps every object). Positions are metres,
/// angles radians; the trainer normalises them.
///
/// Per slot: kind one-hot; x, y, cos θ, sin θ, hidden, held; the primitive's start and end
/// points in the object's frame and relative to its centre in the world frame; whether the
/// start point, the end point lie on it, and whether it is the object acted on
/// ([`acted_on`]); the commanded heading change as cos/sin (pick-place: target heading − θ,
/// rotate: the turn, push: none); the displacement of its centre if it moved rigidly with
/// the gripper (carried, turned about the press point, dragged); whether it rests on the
/// object acted on (and so comes along). Empty slots are all zeros.
///
/// Per ordered pair (receiver i, sender j): the sender's centre relative to the receiver's
/// (dx, dy, distance), whether it lies on the receiver, whether the receiver's centre lies on
/// the sender (what carries what when one of them moves).
///
/// The primitive: class one-hot, start and end points, cos/sin of the angle parameter, the
/// angle itself, the length of the motion.
pub fn features(
    state: &ObjectState,
    class: PrimitiveClass,
    params: [f32; 5],
    slots: usize,
) -> Features {
    let slots = slots.min(state.slots.len());
    let [sx, sy, ex, ey, angle] = params;
    let target = acted_on(state, class, sx, sy, slots);
    let mut slot = vec![0.0; slots * SLOT_FEATURES];
    let mut mask = vec![0.0; slots];
    for (i, s) in state.slots.iter().enumerate().take(slots) {
        let Some(kind) = state.kind(i) else { continue };
        mask[i] = 1.0;
        let f = &mut slot[i * SLOT_FEATURES..(i + 1) * SLOT_FEATURES];
        f[s[0] as usize] = 1.0;
        let (x, y, th) = (s[1], s[2], s[3]);
        let (c, sn) = (th.cos(), th.sin());
        let local = |px: f32, py: f32| {
            let (dx, dy) = (px - x, py - y);
            (c * dx + sn * dy, -sn * dx + c * dy)
        };
        let (lsx, lsy) = local(sx, sy);
        let (lex, ley) = local(ex, ey);
        let turn = match class {
            PrimitiveClass::PickPlace => wrap_angle(angle - th),
            PrimitiveClass::Rotate => angle,
            PrimitiveClass::PushPull => 0.0,
        };
        // Where this object's centre would go if it moved rigidly with the gripper: carried
        // (pick-place: the start point lands on the end point, turned by `turn`), turned
        // about the press point (rotate), dragged (push). The model learns when and how far
        // reality departs from it (wrong object, slips, pushes, walls).
        let (tc, ts) = (turn.cos(), turn.sin());
        let (ox, oy) = (x - sx, y - sy);
        let pivot = match class {
            PrimitiveClass::Rotate => (sx, sy),
            _ => (ex, ey),
        };
        let carried = (
            pivot.0 + tc * ox - ts * oy - x,
            pivot.1 + ts * ox + tc * oy - y,
        );
        // Resting on the object acted on (a visible object of a higher layer whose centre lies
        // on it: the carrot in a dragged bowl, the lid of a dragged box): it comes along.
        // Hidden objects are left out: under a plate stacked on another, the covered food
        // stays with the bottom plate.
        let riding = target.is_some_and(|t| {
            t != i
                && s[4] < 0.5
                && state.kind(t).is_some_and(|kt| {
                    spec_layer(kind) > spec_layer(kt) && on_slot(&state.slots[t], kt, x, y, 0.0)
                })
        });
        let rest = [
            x,
            y,
            c,
            sn,
            s[4],
            s[5],
            lsx,
            lsy,
            lex,
            ley,
            sx - x,
            sy - y,
            ex - x,
            ey - y,
            on_slot(s, kind, sx, sy, GRASP_MARGIN) as u8 as f32,
            on_slot(s, kind, ex, ey, GRASP_MARGIN) as u8 as f32,
            (target == Some(i)) as u8 as f32,
            turn.cos(),
            turn.sin(),
            carried.0,
            carried.1,
            riding as u8 as f32,
        ];
        f[KINDS..].copy_from_slice(&rest);
    }
    let mut pair = vec![0.0; slots * slots * PAIR_FEATURES];
    for i in 0..slots {
        let Some(ki) = state.kind(i) else { continue };
        let si = &state.slots[i];
        for j in 0..slots {
            let Some(kj) = state.kind(j) else { continue };
            if i == j {
                continue;
            }
            let sj = &state.slots[j];
            let (dx, dy) = (sj[1] - si[1], sj[2] - si[2]);
            let p = &mut pair[(i * slots + j) * PAIR_FEATURES..(i * slots + j + 1) * PAIR_FEATURES];
            p.copy_from_slice(&[
                dx,
                dy,
                (dx * dx + dy * dy).sqrt(),
                on_slot(si, ki, sj[1], sj[2], 0.0) as u8 as f32,
                on_slot(sj, kj, si[1], si[2], 0.0) as u8 as f32,
            ]);
        }
    }
    let mut prim = vec![0.0; PRIM_FEATURES];
    prim[class.index()] = 1.0;
    prim[3..].copy_from_slice(&[
        sx,
        sy,
        ex,
        ey,
        angle.cos(),
        angle.sin(),
        angle,
        ((ex - sx).powi(2) + (ey - sy).powi(2)).sqrt(),
    ]);
    Features {
        slots,
        slot,
        pair,
        prim,
        mask,
    }
}

/// Training targets `[slots, TARGETS]` of a transition: Δx, Δy, sin Δθ, cos Δθ, hidden after
/// (empty slots: zeros, masked out of the loss).
pub fn targets(before: &ObjectState, after: &ObjectState, slots: usize) -> Vec<f32> {
    let slots = slots.min(before.slots.len()).min(after.slots.len());
    let mut t = vec![0.0; slots * TARGETS];
    for i in 0..slots {
        if before.kind(i).is_none() {
            continue;
        }
        let (b, a) = (&before.slots[i], &after.slots[i]);
        let dth = wrap_angle(a[3] - b[3]);
        t[i * TARGETS..(i + 1) * TARGETS].copy_from_slice(&[
            a[1] - b[1],
            a[2] - b[2],
            dth.sin(),
            dth.cos(),
            a[4],
        ]);
    }
    t
}

/// The state after a primitive as the model predicts it: `pred` is `[slots, TARGETS]` with
/// Δx, Δy (m), sin Δθ, cos Δθ and the probability of being hidden (kept as a soft value so
/// the planner's cost stays smooth). Nothing is held afterwards; slots past `slots` and
/// empty slots are unchanged.
pub fn apply_prediction(before: &ObjectState, pred: &[f32], slots: usize) -> ObjectState {
    let mut next = before.clone();
    for (i, s) in next.slots.iter_mut().enumerate().take(slots) {
        if s[0] < 0.0 || pred.len() < (i + 1) * TARGETS {
            continue;
        }
        let p = &pred[i * TARGETS..(i + 1) * TARGETS];
        s[1] += p[0];
        s[2] += p[1];
        s[3] = wrap_angle(s[3] + p[2].atan2(p[3]));
        s[4] = p[4].clamp(0.0, 1.0);
        s[5] = 0.0;
    }
    next
}

/// Floors of the per-slot spreads in [`RegionGroup`] weights: below these, differences are
/// noise the expert handles anyway (2 cm, ~9°, a quarter of "hidden").
pub const POS_FLOOR: f32 = 0.02;
pub const ANGLE_FLOOR: f32 = 0.15;
pub const HIDDEN_FLOOR: f32 = 0.25;

/// The start states of the ID demos that share one instruction, and how to measure distance
/// to them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegionGroup {
    pub instruction: String,
    pub starts: Vec<ObjectState>,
    /// Per slot: weights of the squared position, heading and hidden differences, `1/σ²` with
    /// σ the spread of that slot over these starts (floored): an object the demos always put
    /// in the same place matters, one they scatter (a bowl's heading, the plate not asked for)
    /// hardly. Heading weight 0 for round objects.
    pub weights: Vec<[f32; 3]>,
    /// A state is "in the region" when its cost is at most this: the upper quartile of the
    /// starts' leave-one-out costs (how far a demo start typically is from the others). Used by the planner to stop early; the truth is the task's anchor predicate.
    pub threshold: f32,
}

impl RegionGroup {
    fn new(instruction: String, starts: Vec<ObjectState>) -> Self {
        let slots = starts.first().map_or(0, |s| s.slots.len());
        let n = starts.len().max(1) as f32;
        let mut weights = vec![[0.0f32; 3]; slots];
        for (i, w) in weights.iter_mut().enumerate() {
            let Some(kind) = starts.first().and_then(|s| s.kind(i)) else {
                continue;
            };
            let mean = |k: usize| starts.iter().map(|s| s.slots[i][k]).sum::<f32>() / n;
            let (mx, my, mh) = (mean(1), mean(2), mean(4));
            let var_pos = starts
                .iter()
                .map(|s| ((s.slots[i][1] - mx).powi(2) + (s.slots[i][2] - my).powi(2)) / 2.0)
                .sum::<f32>()
                / n;
            // Circular spread of the heading: mean resultant length R → sqrt(−2 ln R).
            let (c, sn) = starts.iter().fold((0.0, 0.0), |(c, sn), s| {
                (c + s.slots[i][3].cos(), sn + s.slots[i][3].sin())
            });
            let r = ((c / n).powi(2) + (sn / n).powi(2)).sqrt().clamp(1e-6, 1.0);
            let sd_angle = (-2.0 * r.ln()).max(0.0).sqrt();
            let var_hidden = starts
                .iter()
                .map(|s| (s.slots[i][4] - mh).powi(2))
                .sum::<f32>()
                / n;
            w[0] = 1.0 / var_pos.sqrt().max(POS_FLOOR).powi(2);
            w[1] = if kind.spec().symmetry == 0 {
                0.0
            } else {
                1.0 / sd_angle.max(ANGLE_FLOOR).powi(2)
            };
            w[2] = 1.0 / var_hidden.sqrt().max(HIDDEN_FLOOR).powi(2);
        }
        let mut g = Self {
            instruction,
            starts,
            weights,
            threshold: 0.0,
        };
        let mut loo: Vec<f32> = (0..g.starts.len())
            .map(|k| {
                let d: Vec<f32> = (0..g.starts.len())
                    .filter(|&j| j != k)
                    .map(|j| g.distance(&g.starts[k], j))
                    .collect();
                soft_min(&d)
            })
            .filter(|d| d.is_finite())
            .collect();
        // The upper quartile: a state counts as "in" once it is as typical as three demo
        // starts in four. (The largest lets a plan stop on the region's fringe, where a
        // centimetre of execution error crosses the anchor tolerances; the median makes it
        // add fine-tuning primitives, each of which risks disturbing the scene.)
        loo.sort_by(f32::total_cmp);
        g.threshold = loo.get(3 * loo.len() / 4).copied().unwrap_or(f32::NAN);
        if !g.threshold.is_finite() {
            // A single demo has no spread to learn from: a few floor units.
            g.threshold = 4.0;
        }
        g
    }

    /// Weighted squared distance of `state` to start `k`. Headings are compared on the full
    /// circle (the task predicates do: a screwdriver turned by π is not "straight"); a slot
    /// whose kind differs from the demo's costs 100.
    pub fn distance(&self, state: &ObjectState, k: usize) -> f32 {
        let demo = &self.starts[k];
        let mut d = 0.0;
        for (i, w) in self.weights.iter().enumerate() {
            let (a, b) = (state.slots.get(i), demo.slots.get(i));
            let (Some(a), Some(b)) = (a, b) else { continue };
            if a[0] != b[0] {
                d += 100.0;
                continue;
            }
            if b[0] < 0.0 {
                continue;
            }
            d += w[0] * ((a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2))
                + w[1] * wrap_angle(a[3] - b[3]).powi(2)
                + w[2] * (a[4] - b[4]).powi(2);
        }
        d
    }

    /// The nearest demo start to `state` and its distance.
    pub fn nearest(&self, state: &ObjectState) -> (f32, usize) {
        (0..self.starts.len())
            .map(|k| (self.distance(state, k), k))
            .fold((f32::INFINITY, 0), |a, b| if b.0 < a.0 { b } else { a })
    }

    /// Cost of `state`: a soft minimum of its distances to the demo starts, i.e. the negative
    /// log-density of a Gaussian kernel density estimate over them (bandwidth
    /// [`KDE_BANDWIDTH`] × the per-slot spreads). Unlike the plain nearest distance it is
    /// lowest where the demos crowd, so a plan aims at the middle of the region rather than
    /// at a lone demo on its edge, where a small execution error crosses the anchor
    /// tolerance.
    pub fn cost(&self, state: &ObjectState) -> f32 {
        let d: Vec<f32> = (0..self.starts.len())
            .map(|k| self.distance(state, k))
            .collect();
        soft_min(&d)
    }
}

/// Kernel bandwidth of [`RegionGroup::cost`], in units of the per-slot spreads.
pub const KDE_BANDWIDTH: f32 = 0.5;

/// `−2h²·ln(mean_k exp(−d_k / 2h²))` of squared distances `d` (log-sum-exp for stability);
/// +∞ for none.
fn soft_min(d: &[f32]) -> f32 {
    let m = d.iter().copied().fold(f32::INFINITY, f32::min);
    if !m.is_finite() {
        return f32::INFINITY;
    }
    let t = 2.0 * KDE_BANDWIDTH * KDE_BANDWIDTH;
    let mean = d.iter().map(|&x| (-(x - m) / t).exp()).sum::<f32>() / d.len() as f32;
    m - t * mean.ln()
}

/// Where the ID demos of a task start, per instruction (multi-task scenes are in distribution
/// for one instruction and not the other).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoRegion {
    pub dataset: PathBuf,
    pub groups: Vec<RegionGroup>,
}

impl DemoRegion {
    /// The first frame's `sim.objects` of every episode of an ID demo dataset.
    pub fn from_dataset(ds: &LeRobotDataset) -> Result<Self> {
        let width = OBJECT_SLOTS * OBJECT_VALUES;
        let mut by_instr: Vec<(String, Vec<ObjectState>)> = Vec::new();
        for episode in 0..ds.num_episodes() {
            let rows = ds.episode(episode)?;
            let Some(Column::F32 { width: w, data }) = rows.get("sim.objects") else {
                return Err(missing(ds, episode, "sim.objects"));
            };
            if *w != width || data.len() < width {
                return Err(missing(ds, episode, "sim.objects"));
            }
            let what = format!("{} episode {episode} frame 0", ds.root().display());
            let s = ObjectState::from_row(&data[..width], &what)?;
            match by_instr.iter_mut().find(|(t, _)| *t == rows.task) {
                Some((_, v)) => v.push(s),
                None => by_instr.push((rows.task.clone(), vec![s])),
            }
        }
        if by_instr.is_empty() {
            return Err(GenError::Invalid(format!(
                "{}: no demo episodes",
                ds.root().display()
            )));
        }
        Ok(Self {
            dataset: ds.root().to_path_buf(),
            groups: by_instr
                .into_iter()
                .map(|(t, v)| RegionGroup::new(t, v))
                .collect(),
        })
    }

    /// Open an ID demo dataset (`DATA/TASK/demos_id`) and read its start region.
    pub fn open(dir: &Path) -> Result<Self> {
        Self::from_dataset(&LeRobotDataset::open(dir)?)
    }

    /// The group of `instruction`.
    pub fn group(&self, instruction: &str) -> Result<&RegionGroup> {
        self.groups
            .iter()
            .find(|g| g.instruction == instruction)
            .ok_or_else(|| {
                GenError::Invalid(format!(
                    "{}: no demo has the instruction {instruction:?} (have: {})",
                    self.dataset.display(),
                    self.groups
                        .iter()
                        .map(|g| format!("{:?}", g.instruction))
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use reset_sim::{Embodiment, Episode, EpisodeSpec, Primitive, Start, TaskId};

    fn state_of(task: TaskId, start: Start, seed: u64) -> (Episode, ObjectState) {
        let ep = Episode::build(&EpisodeSpec { task, start, seed }, Embodiment::Robot).unwrap();
        let s = ObjectState::of_scene(&ep.scene);
        (ep, s)
    }

    #[test]
    fn rows_round_trip_and_bad_rows_are_typed_errors() {
        let (_, s) = state_of(TaskId::RevealBlock, Start::Id, 1);
        assert_eq!(s.used_slots(), 4);
        let back = ObjectState::from_row(&s.to_row(), "t").unwrap();
        assert_eq!(back, s);
        assert_eq!(s.kind(1), Some(ObjectKind::Block));
        assert_eq!(s.kind(7), None);
        assert!(ObjectState::from_row(&[0.0; 5], "t").is_err());
        let mut row = s.to_row();
        row[1] = f32::NAN;
        assert!(ObjectState::from_row(&row, "t").is_err());
        row[1] = 0.0;
        row[0] = 99.0;
        let e = ObjectState::from_row(&row, "here").unwrap_err();
        assert!(e.to_string().contains("here"), "{e}");
    }

    #[test]
    fn features_mark_the_object_acted_on() {
        let (ep, s) = state_of(TaskId::CarrotBowl, Start::Id, 3);
        let carrot = ep.scene.find(ObjectKind::Carrot).unwrap();
        let c = ep.scene.object(carrot).pose;
        let p = Primitive::PickPlace {
            pick: [c.x, c.y],
            place: [0.1, 0.1],
            theta: 0.0,
        };
        let f = features(&s, p.class(), p.params(), 3);
        assert_eq!(f.slot.len(), 3 * SLOT_FEATURES);
        assert_eq!(f.pair.len(), 9 * PAIR_FEATURES);
        assert_eq!(f.prim.len(), PRIM_FEATURES);
        assert_eq!(f.mask, vec![1.0, 1.0, 0.0]);
        assert_eq!(acted_on(&s, p.class(), c.x, c.y, 3), Some(carrot));
        let flag = |i: usize| f.slot[i * SLOT_FEATURES + KINDS + 16];
        assert_eq!(flag(carrot), 1.0);
        assert_eq!(flag(1 - carrot), 0.0);
        assert!(f.slot[2 * SLOT_FEATURES..].iter().all(|&v| v == 0.0));
        assert!(f
            .slot
            .iter()
            .chain(&f.pair)
            .chain(&f.prim)
            .all(|v| v.is_finite()));
    }

    #[test]
    fn targets_and_prediction_invert() {
        let (_, before) = state_of(TaskId::Serve, Start::Id, 5);
        let mut after = before.clone();
        after.slots[1][1] += 0.05;
        after.slots[1][3] = wrap_angle(after.slots[1][3] + 3.0);
        after.slots[2][4] = 1.0;
        let n = before.used_slots();
        let t = targets(&before, &after, n);
        let back = apply_prediction(&before, &t, n);
        for (a, b) in back.slots.iter().zip(&after.slots) {
            for k in 0..OBJECT_VALUES {
                let d = if k == 3 {
                    wrap_angle(a[k] - b[k])
                } else {
                    a[k] - b[k]
                };
                assert!(d.abs() < 1e-5, "{a:?} vs {b:?}");
            }
        }
    }

    #[test]
    fn demo_region_separates_id_from_ood_starts() {
        for task in TaskId::ALL {
            let instr_of = |seed| {
                Episode::build(
                    &EpisodeSpec {
                        task,
                        start: Start::Id,
                        seed,
                    },
                    Embodiment::Robot,
                )
                .unwrap()
            };
            let mut groups: Vec<(String, Vec<ObjectState>)> = Vec::new();
            for seed in 0..20 {
                let ep = instr_of(seed);
                let s = ObjectState::of_scene(&ep.scene);
                let t = ep.instruction_text().to_string();
                match groups.iter_mut().find(|(g, _)| *g == t) {
                    Some((_, v)) => v.push(s),
                    None => groups.push((t, vec![s])),
                }
            }
            let region = DemoRegion {
                dataset: PathBuf::from("mem"),
                groups: groups
                    .into_iter()
                    .map(|(t, v)| RegionGroup::new(t, v))
                    .collect(),
            };
            let (mut id_cost, mut ood_cost) = (Vec::new(), Vec::new());
            for seed in 100..110 {
                let (ep, s) = state_of(task, Start::Id, seed);
                id_cost.push(region.group(ep.instruction_text()).unwrap().cost(&s));
                for v in task.task().variants() {
                    let (ep, s) = state_of(task, Start::Ood(v.to_string()), seed);
                    ood_cost.push(region.group(ep.instruction_text()).unwrap().cost(&s));
                }
            }
            let med = |mut v: Vec<f32>| {
                v.sort_by(f32::total_cmp);
                v[v.len() / 2]
            };
            let (mi, mo) = (med(id_cost), med(ood_cost));
            assert!(mo > 3.0 * mi, "{task}: ID median {mi}, OOD median {mo}");
        }
    }

    #[test]
    fn symmetries_form_the_square_group_and_commute_with_features() {
        let (ep, s) = state_of(TaskId::ScrewdriverRack, Start::Id, 2);
        let d = ep
            .scene
            .object(ep.scene.find(ObjectKind::Screwdriver).unwrap())
            .pose;
        let p = Primitive::Rotate {
            at: [d.x, d.y],
            delta: 0.7,
        };
        let f0 = features(&s, p.class(), p.params(), 2);
        for g in 0..SYMMETRIES {
            let (x, y) = transform_point(g, 0.1, 0.02);
            assert!(((x * x + y * y) - 0.0104).abs() < 1e-6);
            let s2 = transform_state(g, &s);
            let p2 = transform_params(g, p.class(), p.params());
            let f = features(&s2, p.class(), p2, 2);
            // Frame-invariant features (what lies on what, distances, the acted-on flag) agree.
            for i in 0..2 {
                for k in [KINDS + 14, KINDS + 15, KINDS + 16] {
                    assert_eq!(
                        f.slot[i * SLOT_FEATURES + k],
                        f0.slot[i * SLOT_FEATURES + k]
                    );
                }
            }
            assert!((f.pair[2] - f0.pair[2]).abs() < 1e-5);
        }
        // Mirror twice is the identity; four quarter turns too.
        let back = transform_state(4, &transform_state(4, &s));
        let round = (0..4).fold(s.clone(), |acc, _| transform_state(1, &acc));
        for t in [back, round] {
            for (a, b) in t.slots.iter().zip(&s.slots) {
                assert!((a[1] - b[1]).abs() < 1e-5 && wrap_angle(a[3] - b[3]).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn acted_on_agrees_with_the_simulator() {
        // The top plate of a stack, exactly.
        for seed in 0..6 {
            let (ep, s) = state_of(TaskId::Serve, Start::Ood("plate_blocked".into()), seed);
            let n = s.used_slots();
            for o in ep.scene.objects() {
                let (x, y) = (o.pose.x, o.pose.y);
                let top = ep.scene.topmost_at(x, y, 0.0);
                assert_eq!(
                    acted_on(&s, PrimitiveClass::PushPull, x, y, n),
                    top,
                    "seed {seed} at {}",
                    o.kind
                );
            }
        }
        // Random points on every task's starts, for grasps (1 cm margin) and presses.
        let mut rng = reset_sim::SimRng::new(3);
        let (mut agree, mut n) = (0, 0);
        for task in TaskId::ALL {
            for start in std::iter::once(Start::Id).chain(
                task.task()
                    .variants()
                    .iter()
                    .map(|v| Start::Ood(v.to_string())),
            ) {
                for seed in 0..5 {
                    let (ep, s) = state_of(task, start.clone(), seed);
                    for _ in 0..40 {
                        let (x, y) = (rng.sym(0.25), rng.sym(0.25));
                        for (class, margin) in [
                            (PrimitiveClass::PickPlace, GRASP_MARGIN),
                            (PrimitiveClass::Rotate, 0.0),
                        ] {
                            let truth = ep.scene.topmost_at(x, y, margin);
                            if truth.is_some() {
                                agree +=
                                    usize::from(acted_on(&s, class, x, y, s.used_slots()) == truth);
                                n += 1;
                            }
                        }
                    }
                }
            }
        }
        assert!(n > 300 && agree as f64 >= 0.97 * n as f64, "{agree}/{n}");
    }

    #[test]
    fn carried_displacement_matches_a_real_pick_and_place() {
        let (mut ep, s) = state_of(TaskId::ScrewdriverRack, Start::Ood("rotated".into()), 7);
        let id = ep.scene.find(ObjectKind::Screwdriver).unwrap();
        let d = ep.scene.object(id).pose;
        // Off-centre along the handle, turned back to straight.
        let (px, py) = d.transform_point(0.03, 0.0);
        let p = Primitive::PickPlace {
            pick: [px, py],
            place: [0.05, -0.1],
            theta: 0.1,
        };
        let f = features(&s, p.class(), p.params(), 2);
        let k = id * SLOT_FEATURES + SLOT_FEATURES - 3;
        let (fx, fy) = (f.slot[k], f.slot[k + 1]);
        let out = reset_sim::execute(
            &mut ep.scene,
            p,
            &reset_sim::MotionStyle::robot(),
            |_, _| {},
        )
        .unwrap();
        assert!(out.completed, "{out:?}");
        let a = ep.scene.object(id).pose;
        assert!(
            (a.x - d.x - fx).abs() < 0.01 && (a.y - d.y - fy).abs() < 0.01,
            "moved ({}, {}), feature ({fx}, {fy})",
            a.x - d.x,
            a.y - d.y
        );
    }

    #[test]
    fn contents_ride_on_what_is_dragged() {
        // A plate-far serve start: dragging the far plate drags its food; the other plate's
        // food does not ride.
        let (ep, s) = state_of(TaskId::Serve, Start::Ood("plate_far".into()), 0);
        let p = ep
            .task()
            .expert_primitive(&ep.scene, ep.instruction)
            .unwrap();
        let f = features(&s, p.class(), p.params(), s.used_slots());
        let riding = |i: usize| f.slot[(i + 1) * SLOT_FEATURES - 1];
        let acted = |i: usize| f.slot[i * SLOT_FEATURES + KINDS + 16];
        let target = (0..s.used_slots()).find(|&i| acted(i) == 1.0).unwrap();
        assert!(matches!(
            s.kind(target),
            Some(ObjectKind::BurgerPlate | ObjectKind::BananaPlate)
        ));
        let n_riding = (0..s.used_slots()).filter(|&i| riding(i) == 1.0).count();
        assert_eq!(n_riding, 1, "exactly the dragged plate's food rides");
    }
}
