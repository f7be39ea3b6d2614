//! The flow generator `g` (paper §4.2): from the first frame of a scene, how a person would
//! move its objects, as the relative flow of a 20×20 query grid over 17 steps.
//!
//! A Genie-style spatio-temporal transformer (Bruce et al. 2024) over the encoder's patch
//! tokens, as the authors build it: the 20×20 patch grid is regrouped into 4×4 groups of 5×5
//! tokens (16 spatial tokens of width 25·C), normalised and projected to `d`; the 16 tokens are
//! repeated over the T = 17 output steps with a sinusoidal spatial and a learnable temporal
//! encoding (plus, for the multi-task case, a learnable instruction embedding); blocks of
//! spatial attention, causal temporal attention with RoPE and a 4× GELU MLP follow; a linear
//! head gives each token the 2-D flow of its 5×5 query points at each step.
//!
//! With `cell_head` > 0 (the `cpu` default) the head also sees each query point's own patch
//! feature: the flow of point `p` in token `s` at step `t` is `MLP(token(s, t) + cell(p))`.
//! A linear head must decode 25 points from one token vector and, trained on 20 videos, only
//! learns their mean; with the cell feature it can say "points on the object move with the
//! token, points on the table stay", which is what a rearrangement looks like. The authors'
//! linear head is `cell_head = 0`.
//!
//! Flows are predicted in units of `flow_scale` pixels (targets are divided by it).
//!
//! With `cumulative` (the `cpu` default) the head's output at step `t` is each point's
//! displacement from its start, and the per-step flow is the difference of consecutive
//! outputs: where an object ends up is then one output, not a sum of 17 that must each be
//! right, and the loss adds `cumulative_weight` × the error of those displacements. The
//! loss counts only the (step, point) pairs the tracker followed (a mask of 1s and 0s):
//! a lost point's positions are the tracker's guesses, not motion to imitate.
//!
//! With `goal_head` (the `cpu` default; needs `cumulative` and the per-point head) each
//! point's displacement is a learned blend `a·(A_t − p) + (1 − a)·D_t` of going to an
//! absolute place `A_t` on the image and moving by a relative `D_t`, with the gate `a` its
//! own. People put things in places (the bowl where the demos had it, the plate on its
//! spot): for such an object `A_t` is the same in every video while the displacement `G − p`
//! depends on where it started, which 20 videos cannot teach a regression to extrapolate;
//! a turn in place is a displacement. The network learns per point which it is.
//!
//! With `group_head` (needs `goal_head`) the object that moves is also moved as one. Each
//! point says how much it belongs to it (`m`, a logit averaged over the steps, trained with a
//! cross-entropy against "this point moves" besides the flow loss), and the members move by
//! `α·s_t·(P − c) + (1 − α)·D̄_t`: a learned place `P` per instruction (where people put the
//! bowl), reached along a learned progress `s_t ∈ (0, 1)` from the members' centroid `c`,
//! blended by a learned `α` with the members' mean displacement `D̄_t`. Trained on 20 videos,
//! a per-point goal must say where *that point* of the bowl ends, from features that barely
//! tell the bowl's rim from its centre; one place for the whole object is a constant to learn,
//! and the bowl's centre comes from which points belong to it. A turn has no common
//! displacement, so its points keep `m` near 0, or `α` goes to 0.
//!
//! One place per instruction is wrong where *which* object moves decides where it goes:
//! asked to serve the burger, people bring its plate home when it is far, but move the
//! banana's plate to *its* spot when it is stacked on the burger's. With `group_places` = k
//! the head learns k places shared by the instructions, and each point also gives k choice
//! logits; the members' mean of them picks the place by a softmax, so the points
//! that move, which see what the object is, say where it goes. The places start apart on a
//! circle, or equal places would get equal gradients and never part.
//!
//! With `choice_by_appearance` those logits come from each point's own patch feature through
//! one linear map, not from the tokens: the tokens also carry where a point is, and on 16
//! training clips serve's generator learnt partly "a plate on the left goes left" (in the
//! blocked starts the moving plate always stands on the other's spot), so a far plate was
//! sent by where it stood, not by its colour. With `hard_choice` the members go to the one
//! place chosen (see `choose_place`). The trainer turns both on for chosen places; serve's
//! far plates then ended within 4 cm of their spot on 26 and 24 of 40 validation starts
//! (two seeds), against 7 and 14 with the blended, token-chosen places.
//!
//! The members' centroid, mean displacement and place choice weigh each point by `m` raised to
//! `group_sharpness`: weighed by `m` itself, the hundreds of still points of a scene, each at a
//! membership of a few per cent, could outweigh the object's few dozen.
//!
//! Trained, the blend `m·group + (1 − m)·own` is soft, so the membership can learn; at
//! inference ([`FlowGenerator::forward`]) a point belongs or not (`m > 0.5`), and the members
//! move exactly as one. Why: members' memberships are below 1, and their own
//! displacements are shorter than the group's, so with the soft blend the controller's first
//! drags of serve's far plates covered a median 0.86 of the way home (0.95 rounded), leaving
//! plates 4–7 cm short, just outside their anchor region.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{LayerNorm, Linear};
use burn::tensor::{Int, Tensor};
use reset_nn::blocks::pos_encoding::{
    sinusoidal_table, LearnedPositionConfig, LearnedPositionEncoding,
};
use reset_nn::blocks::spatio_temporal::{SpatioTemporalBlock, SpatioTemporalConfig};
use reset_nn::fused::{gelu, layer_norm, linear};
use reset_nn::Init;

/// Configuration of [`FlowGenerator`].
#[derive(Config, Debug, PartialEq)]
pub struct FlowGeneratorConfig {
    /// Channels of the encoder's patch grid.
    pub channels: usize,
    /// Side of the (resized) patch grid = side of the query grid.
    #[config(default = 20)]
    pub grid: usize,
    /// Side of a token group (the grid is split into `(grid/group)²` spatial tokens).
    #[config(default = 5)]
    pub group: usize,
    /// Flow steps predicted (18 sampled frames → 17 deltas).
    #[config(default = 17)]
    pub steps: usize,
    /// Token width.
    #[config(default = 64)]
    pub d_model: usize,
    /// Attention heads.
    #[config(default = 4)]
    pub n_heads: usize,
    /// Spatio-temporal blocks.
    #[config(default = 2)]
    pub n_blocks: usize,
    /// Instructions to condition on (0: unconditioned).
    #[config(default = 0)]
    pub n_instructions: usize,
    /// Pixels per output unit.
    #[config(default = 10.0)]
    pub flow_scale: f32,
    /// Width of the per-point head that also sees each point's patch feature (0: the
    /// authors' linear head over the token alone).
    #[config(default = 0)]
    pub cell_head: usize,
    /// Predict displacements from the start and take their differences (see the module docs;
    /// the authors predict the per-step flow directly).
    #[config(default = false)]
    pub cumulative: bool,
    /// Weight of the displacement-from-start error in the loss (0: the authors' MSE on the
    /// per-step flow alone).
    #[config(default = 0.0)]
    pub cumulative_weight: f32,
    /// Blend an absolute goal and a relative displacement per point (see the module docs).
    #[config(default = false)]
    pub goal_head: bool,
    /// Move the object that moves as one, to a learned place (see the module docs; needs
    /// `goal_head`), with this weight on the membership cross-entropy in the loss (`None`:
    /// off; an `Option` so that configs saved before the field existed still load).
    pub group_head: Option<f32>,
    /// With the group head, choose among this many learned places, shared by the
    /// instructions, by what the members look like (see the module docs; `None`: one place
    /// per instruction, chosen by it).
    pub group_places: Option<usize>,
    /// With the group head, the members' centroid, mean displacement and place choice weigh
    /// each point by its membership raised to this power (see the module docs; `None`: 1,
    /// as the runs saved before the field were trained).
    pub group_sharpness: Option<f32>,
    /// With chosen places, each point's choice logits come from its own patch feature alone
    /// (what the object there looks like), not from the tokens, which also carry where the
    /// point is (see the module docs; `None`: from the tokens, as runs saved before it).
    pub choice_by_appearance: Option<bool>,
    /// With chosen places, move the members to the one place they choose most (the softmax's
    /// gradient passed straight through), not to a softmax blend of the places (see the
    /// module docs; `None`: the blend, as runs saved before it).
    pub hard_choice: Option<bool>,
}

impl FlowGeneratorConfig {
    /// The default size: trains in minutes on two cores.
    pub fn cpu(channels: usize) -> Self {
        Self::new(channels)
            .with_cell_head(32)
            .with_cumulative(true)
            .with_cumulative_weight(1.0)
            .with_goal_head(true)
    }

    /// The authors' size: 16 blocks, d 768, 16 heads.
    pub fn paper(channels: usize) -> Self {
        Self::new(channels)
            .with_d_model(768)
            .with_n_heads(16)
            .with_n_blocks(16)
    }

    /// Spatial tokens per step.
    pub fn tokens(&self) -> usize {
        (self.grid / self.group).pow(2)
    }

    /// Build with seeded parameters.
    pub fn init(&self, init: &mut Init) -> FlowGenerator {
        assert!(
            self.group > 0 && self.grid % self.group == 0,
            "grid {} must be a multiple of group {}",
            self.grid,
            self.group
        );
        let (d, g2c) = (self.d_model, self.group * self.group * self.channels);
        // The goal head needs displacements from the start and the per-point head.
        let goal_head = self.goal_head && self.cumulative && self.cell_head > 0;
        let group_head = goal_head && self.group_head.is_some();
        let places = self.group_places.filter(|&k| k > 0);
        let by_appearance =
            group_head && places.is_some() && self.choice_by_appearance.unwrap_or(false);
        let head_channels = match (goal_head, group_head) {
            (_, true) if by_appearance => 6,
            (_, true) => 6 + places.unwrap_or(0),
            (true, false) => 5,
            _ => 2,
        };
        FlowGenerator {
            in_norm: init.layer_norm(g2c),
            proj: init.linear(g2c, d, true),
            time: LearnedPositionConfig::new(self.steps, d).init(init),
            instruction: (self.n_instructions > 0)
                .then(|| init.normal([self.n_instructions, d], 0.02)),
            blocks: (0..self.n_blocks)
                .map(|_| SpatioTemporalConfig::new(d, self.n_heads).init(init))
                .collect(),
            out_norm: init.layer_norm(d),
            head: (self.cell_head == 0).then(|| init.linear(d, 2 * self.group * self.group, true)),
            cell: (self.cell_head > 0).then(|| CellHead {
                norm: init.layer_norm(self.channels),
                cell: init.linear(self.channels, self.cell_head, true),
                token: init.linear(d, self.cell_head, true),
                out: init.linear(self.cell_head, head_channels, true),
            }),
            grid: self.grid,
            group: self.group,
            steps: self.steps,
            flow_scale: self.flow_scale,
            cumulative: self.cumulative,
            cumulative_weight: self.cumulative_weight,
            goal_head,
            place: group_head.then(|| {
                let radius = 50.0 / (PLACE_SCALE * self.flow_scale);
                let starts: Vec<[f32; 2]> = match places {
                    Some(k) => spread_places(k)
                        .into_iter()
                        .map(|[x, y]| [radius * x, radius * y])
                        .collect(),
                    // One place per instruction, each starting at the image centre.
                    None => vec![[0.0, 0.0]; self.n_instructions.max(1)],
                };
                init.param_from(
                    place_rows(&starts, self.steps),
                    [starts.len(), 3 + self.steps],
                )
            }),
            chosen_places: group_head && places.is_some(),
            choice: places
                .filter(|_| by_appearance)
                .map(|k| init.linear(self.channels, k, true)),
            hard_choice: self.hard_choice.unwrap_or(false),
            group_sharpness: self.group_sharpness.unwrap_or(1.0),
            membership_weight: self.group_head.unwrap_or(0.0),
        }
    }
}

/// The per-point head: `out(gelu(token(x_s,t) + cell(f_p)))`.
#[derive(Module, Debug)]
pub struct CellHead {
    /// Norm of the point's patch feature.
    pub norm: LayerNorm,
    /// C → h.
    pub cell: Linear,
    /// d → h.
    pub token: Linear,
    /// h → 2.
    pub out: Linear,
}

/// Patch grid (+ instruction) → relative flow (see the module docs).
#[derive(Module, Debug)]
pub struct FlowGenerator {
    /// Norm of the regrouped 25·C token.
    pub in_norm: LayerNorm,
    /// 25·C → d.
    pub proj: Linear,
    /// Learnable encoding of the step index.
    pub time: LearnedPositionEncoding,
    /// One embedding per instruction (multi-task).
    pub instruction: Option<Param<Tensor<2>>>,
    /// Spatio-temporal blocks.
    pub blocks: Vec<SpatioTemporalBlock>,
    /// Final norm.
    pub out_norm: LayerNorm,
    /// d → 2 × group² (the flow of each of the token's query points), when `cell_head` = 0.
    pub head: Option<Linear>,
    /// The per-point head, when `cell_head` > 0.
    pub cell: Option<CellHead>,
    grid: usize,
    group: usize,
    steps: usize,
    flow_scale: f32,
    cumulative: bool,
    cumulative_weight: f32,
    goal_head: bool,
    /// The group head's places, one row per instruction (or the `group_places` rows the
    /// members choose among): `P` (2, about the image centre, in units of `flow_scale`), gate
    /// logit `α` (1) and progress logits `s_t` (T).
    pub place: Option<Param<Tensor<2>>>,
    /// The place rows are chosen by the members (`group_places`), not by the instruction.
    chosen_places: bool,
    /// C → k: each point's place-choice logits from its own patch feature
    /// (`choice_by_appearance`); `None`: they are channels of the per-point head.
    pub choice: Option<Linear>,
    /// The members go to the argmax place (`hard_choice`).
    hard_choice: bool,
    /// The power of the membership in the group's weights (`group_sharpness`).
    group_sharpness: f32,
    membership_weight: f32,
}

/// Running sums over dim 1 of `[B, T, N, 2]`: the displacement from the start after each step.
fn cumsum_steps(flow: Tensor<4>) -> Tensor<4> {
    let [b, t, n, two] = flow.dims();
    let lower: Vec<f32> = (0..t * t)
        .map(|k| if k % t <= k / t { 1.0 } else { 0.0 })
        .collect();
    let lower =
        Tensor::<2>::from_data(burn::tensor::TensorData::new(lower, [t, t]), &flow.device())
            .unsqueeze_dim::<3>(0)
            .repeat_dim(0, b);
    lower
        .matmul(flow.reshape([b, t, n * two]))
        .reshape([b, t, n, two])
}

/// Differences over dim 1 of `[B, T, N, 2]` displacements from the start (the inverse of
/// [`cumsum_steps`]).
fn steps_of(displacement: Tensor<4>) -> Tensor<4> {
    let [b, t, n, two] = displacement.dims();
    let zero = Tensor::<4>::zeros([b, 1, n, two], &displacement.device());
    let before = Tensor::cat(vec![zero, displacement.clone().narrow(1, 0, t - 1)], 1);
    displacement - before
}

/// The goal head's output `[B, T, G², 5]` (relative `D`, absolute `A` about the image centre,
/// gate logit) and the query positions `p` `[1, 1, G², 2]` ([`query_positions`]) →
/// displacement `a·(A − p) + (1 − a)·D` `[B, T, G², 2]`, all in units of `flow_scale` pixels.
fn blend_goal(y: Tensor<4>, query: Tensor<4>) -> Tensor<4> {
    let relative = y.clone().narrow(3, 0, 2);
    let goal = y.clone().narrow(3, 2, 2);
    let gate = burn::tensor::activation::sigmoid(y.narrow(3, 4, 1));
    (goal - query) * gate.clone() + relative * gate.neg().add_scalar(1.0)
}

/// A point that ends more than this many pixels from its start belongs to the moving object
/// (the group head's membership target).
const MEMBER_PX: f32 = 2.0;

/// Units of the group head's place parameter, in units of `flow_scale`.
const PLACE_SCALE: f32 = 10.0;
/// Scale of the group head's gate and progress logits.
const LOGIT_SCALE: f32 = 5.0;

/// Where the gate `α` of a place starts: 0.95, "the object goes to the place". With 20 videos
/// both of the head's explanations fit the training clips (the place, or the members' mean
/// per-point displacement, which can memorise them), so the start decides which one is
/// learned. From α = 0.5 serve's generator ended at α ≈ 0.75, and a quarter of every plate's
/// move came from the memorised displacement: a plate far from any seen start moved about
/// 60% of the way home. People put things in places; the per-point displacement is left for
/// the clips the place cannot explain.
const PLACED_GATE: f32 = 0.95;

/// Place rows `[P, α, s_t]` flattened, `[places.len(), 3 + steps]`: each place at `P` (units
/// of `flow_scale` × [`PLACE_SCALE`]), its gate at [`PLACED_GATE`], progress logits 0 (the ramp).
fn place_rows(places: &[[f32; 2]], steps: usize) -> Vec<f32> {
    let gate = (PLACED_GATE / (1.0 - PLACED_GATE)).ln() / LOGIT_SCALE;
    places
        .iter()
        .flat_map(|p| {
            [p[0], p[1], gate]
                .into_iter()
                .chain(std::iter::repeat_n(0.0, steps))
        })
        .collect()
}

/// Where the `k` chosen places start: on a circle of 50 px about the image centre, so that
/// the places differ from the first step and each is pulled toward the clips that choose it
/// (equal places would get equal gradients and stay one).
fn spread_places(k: usize) -> Vec<[f32; 2]> {
    (0..k)
        .map(|i| {
            let angle = std::f32::consts::TAU * i as f32 / k as f32;
            [angle.cos(), angle.sin()]
        })
        .collect()
}

/// Query positions `[1, 1, G², 2]` in units of `flow_scale` about the image centre.
fn query_positions(grid: usize, flow_scale: f32, device: &burn::tensor::Device) -> Tensor<4> {
    let g = grid;
    let cell = 224.0 / g as f32;
    let centre = 112.0 / flow_scale;
    let query: Vec<f32> = (0..g * g)
        .flat_map(|q| {
            [
                (((q % g) as f32 + 0.5) * cell) / flow_scale - centre,
                (((q / g) as f32 + 0.5) * cell) / flow_scale - centre,
            ]
        })
        .collect();
    let points = g * g;
    Tensor::<2>::from_data(burn::tensor::TensorData::new(query, [points, 2]), device)
        .reshape([1, 1, points, 2])
}

/// The group head (see the module docs): per-point displacements `disp [B, T, N, 2]`,
/// membership logits averaged over the steps `[B, 1, N, 1]` and each item's place row
/// `[B, 3 + T]` (`P`, `α`, `s_t`) → `m·(α·s_t·(P − c) + (1 − α)·D̄_t) + (1 − m)·disp`, with `m`
/// the sigmoid of the logits, `c` the members' centroid and `D̄_t` their mean displacement.
/// With `hard_members` (inference) the blend's `m` is rounded to 0 or 1; the centroid and the
/// mean still weigh the points by the soft `m`.
fn group_move(
    disp: Tensor<4>,
    membership: Tensor<4>,
    place: Tensor<2>,
    query: Tensor<4>,
    sharpness: f32,
    hard_members: bool,
) -> Tensor<4> {
    let [b, t, _, _] = disp.dims();
    let m = burn::tensor::activation::sigmoid(membership); // [B, 1, N, 1]
    let w = sharpened(m.clone(), sharpness);
    let m = if hard_members {
        m.greater_elem(0.5).float()
    } else {
        m
    };
    let centroid = members_mean(query, &w); // [B, 1, 1, 2]
    let mean = members_mean(disp.clone(), &w); // [B, T, 1, 2]

    // The parameters are scaled so that Adam, which moves each by about the learning rate per
    // step, can bring them where they belong within a training: the place lies up to 11
    // units from the centre, and a sure gate or progress needs logits of ±4.
    let goal = place
        .clone()
        .narrow(1, 0, 2)
        .mul_scalar(PLACE_SCALE)
        .reshape([b, 1, 1, 2]);
    let alpha =
        burn::tensor::activation::sigmoid(place.clone().narrow(1, 2, 1).mul_scalar(LOGIT_SCALE))
            .reshape([b, 1, 1, 1]);
    // Progress starts as a ramp from sigmoid(−4) to sigmoid(4) over the steps.
    let ramp: Vec<f32> = (0..t)
        .map(|k| -4.0 + 8.0 * k as f32 / (t.max(2) - 1) as f32)
        .collect();
    let ramp = Tensor::<2>::from_data(burn::tensor::TensorData::new(ramp, [1, t]), &place.device());
    let progress =
        burn::tensor::activation::sigmoid(place.narrow(1, 3, t).mul_scalar(LOGIT_SCALE) + ramp)
            .reshape([b, t, 1, 1]);
    let placed = (goal - centroid) * progress; // [B, T, 1, 2]
    let group = placed * alpha.clone() + mean * alpha.neg().add_scalar(1.0);
    group * m.clone() + disp * m.neg().add_scalar(1.0)
}

/// Membership `m ∈ (0, 1)` raised to `sharpness` (exactly `m` at 1: how runs saved before
/// `group_sharpness` were trained).
fn sharpened(m: Tensor<4>, sharpness: f32) -> Tensor<4> {
    if sharpness == 1.0 {
        m
    } else {
        m.powf_scalar(sharpness)
    }
}

/// The mean over the points (dim 2) of `x [B, T, N, C]` weighted by `w [B, 1, N, 1]` →
/// `[B, T, 1, C]` (the 1e-3 keeps a scene where no point belongs finite).
fn members_mean(x: Tensor<4>, w: &Tensor<4>) -> Tensor<4> {
    let weight = w.clone().sum_dim(2).add_scalar(1e-3); // [B, 1, 1, 1]
    (x * w.clone()).sum_dim(2) / weight
}

/// The chosen-places group head's row `[B, 3 + T]`: the places `[k, 3 + T]` weighed by the
/// softmax of the choice logits `[B, 1, N, k]` averaged over the members (weighted by the
/// sigmoid of the membership logits `[B, 1, N, 1]` raised to `sharpness`): which place the
/// moving object goes to is decided by the points that move, which see what the object is.
///
/// With `hard`, the row is the place of largest weight, with the softmax's gradient (a
/// straight-through estimate). A blend of two places is no place: trained with it, serve's
/// generator set its two places 3.5 cm beyond the plates' spots, so that the training clips'
/// blends landed on them, and a plate whose choice was less sure on a new start was sent
/// toward the middle of the table. Hard, the places are the spots (within 1 cm).
fn choose_place(
    choice: Tensor<4>,
    membership: Tensor<4>,
    places: Tensor<2>,
    sharpness: f32,
    hard: bool,
) -> Tensor<2> {
    let [b, _, _, k] = choice.dims();
    let w = sharpened(burn::tensor::activation::sigmoid(membership), sharpness);
    let logits = members_mean(choice, &w).reshape([b, k]);
    let soft = burn::tensor::activation::softmax(logits, 1);
    if !hard {
        return soft.matmul(places);
    }
    // One-hot of the largest weight (ties, of measure zero, would share it).
    let best = soft.clone().max_dim(1).repeat_dim(1, k);
    let one_hot = soft.clone().greater_equal(best).float();
    (one_hot + soft.clone() - soft.detach()).matmul(places)
}

impl FlowGenerator {
    /// Shapes: `grid [B, G, G, C]` (G = 20), `instruction [B]` (ids, if conditioned) →
    /// flow `[B, T, G·G, 2]` in pixels (T = 17; points in row-major grid order, as
    /// `reset_tracks::grid_queries` lays them out).
    /// With the group head, each point moves with the group or on its own, not a blend (see
    /// the module docs); [`FlowGenerator::loss`] trains the soft blend.
    pub fn forward(&self, grid: Tensor<4>, instruction: Option<Tensor<1, Int>>) -> Tensor<4> {
        let (raw, _) = self.head_output(grid, instruction, true);
        let flow = if self.cumulative { steps_of(raw) } else { raw };
        flow.mul_scalar(self.flow_scale)
    }

    /// The head's output `[B, T, G², 2]` in units of `flow_scale`: displacements from the
    /// start when `cumulative`, else the per-step flow; with the group head also each point's
    /// membership logit `[B, G²]`.
    fn head_output(
        &self,
        grid: Tensor<4>,
        instruction: Option<Tensor<1, Int>>,
        hard_members: bool,
    ) -> (Tensor<4>, Option<Tensor<2>>) {
        let instruction_ids = instruction.clone();
        let [b, gh, gw, c] = grid.dims();
        assert_eq!(
            (gh, gw),
            (self.grid, self.grid),
            "patch grid must be {0}×{0}",
            self.grid
        );
        let (k, n) = (self.group, self.grid / self.group);
        // [B, n, k, n, k, C] → [B, n, n, k, k, C] → [B, n², k²·C].
        let tokens = grid
            .reshape([b, n, k, n, k, c])
            .permute([0, 1, 3, 2, 4, 5])
            .reshape([b, n * n, k * k * c]);
        let cells = tokens.clone().reshape([b, n * n, k * k, c]); // [B, S, k², C]
        let x = linear(layer_norm(tokens, &self.in_norm), &self.proj); // [B, S, d]
        let (d, device) = (x.dims()[2], x.device());
        let x = x + sinusoidal_table(n * n, d, &device).unsqueeze_dim::<3>(0);
        // Repeat over time, add the step encoding: [B, T, S, d].
        let t = self.steps;
        let mut x = x.unsqueeze_dim::<4>(1).repeat_dim(1, t);
        let time = self.time.table.val().narrow(0, 0, t).reshape([1, t, 1, d]);
        x = x + time;
        if let (Some(table), Some(ids)) = (&self.instruction, instruction) {
            let e = table.val().select(0, ids).reshape([b, 1, 1, d]);
            x = x + e;
        }
        for block in &self.blocks {
            x = block.forward(x);
        }
        // [B, T, S, 2k²] → [B, T, n, n, k, k, 2] → [B, T, n, k, n, k, 2] → [B, T, G², 2].
        let x = layer_norm(x, &self.out_norm);
        // Each point's own normalised patch feature, for the per-point head (and the
        // appearance choice below).
        let normed_cells = self.cell.as_ref().map(|head| layer_norm(cells, &head.norm));
        let y = match (&self.cell, normed_cells.clone(), &self.head) {
            (Some(head), Some(normed), _) => {
                // [B, T, S, 1, h] + [B, 1, S, k², h] → [B, T, S, k², 2].
                let tok = linear(x, &head.token).unsqueeze_dim::<5>(3);
                let cell = linear(normed, &head.cell).unsqueeze_dim::<5>(1);
                linear(gelu(tok + cell), &head.out)
            }
            (None, _, Some(lin)) => linear(x, lin).reshape([b, t, n * n, k * k, 2]),
            _ => unreachable!("init builds one of the heads"),
        };
        let channels = y.dims()[4];
        let y = y
            .reshape([b, t, n, n, k, k, channels])
            .permute([0, 1, 2, 4, 3, 5, 6])
            .reshape([b, t, n * n * k * k, channels]);
        if !self.goal_head {
            return (y, None);
        }
        let query = query_positions(self.grid, self.flow_scale, &y.device());
        let Some(place) = &self.place else {
            return (blend_goal(y, query), None);
        };
        // One membership logit per point: its mean over the steps, [B, 1, G², 1].
        let membership = y.clone().narrow(3, 5, 1).mean_dim(1);
        let rows = if self.chosen_places {
            let choice = match (&self.choice, normed_cells) {
                (Some(choice), Some(normed)) => {
                    // [B, S, k², C] → [B, S, k², P] → [B, n, n, k, k, P] → [B, 1, G², P].
                    let logits = linear(normed, choice);
                    let p = logits.dims()[3];
                    logits
                        .reshape([b, n, n, k, k, p])
                        .permute([0, 1, 3, 2, 4, 5])
                        .reshape([b, 1, n * n * k * k, p])
                }
                _ => y.clone().narrow(3, 6, channels - 6).mean_dim(1), // [B, 1, G², k]
            };
            choose_place(
                choice,
                membership.clone(),
                place.val(),
                self.group_sharpness,
                self.hard_choice,
            )
        } else {
            match instruction_ids {
                Some(ids) => place.val().select(0, ids),
                None => place.val().narrow(0, 0, 1).repeat_dim(0, b),
            }
        };
        let moved = group_move(
            blend_goal(y.narrow(3, 0, 5), query.clone()),
            membership.clone(),
            rows,
            query,
            self.group_sharpness,
            hard_members,
        );
        (moved, Some(membership.reshape([b, n * n * k * k])))
    }

    /// Masked squared error (in units of `flow_scale`) against target flows `[B, T, G², 2]`
    /// in pixels: the per-step flow's, plus `cumulative_weight` × the displacement-from-start's,
    /// each averaged over the (step, point) pairs where `mask [B, T, G²]` is 1 (the
    /// tracker's prefix visibility: 1 until a point is lost).
    pub fn loss(
        &self,
        grid: Tensor<4>,
        instruction: Option<Tensor<1, Int>>,
        target: Tensor<4>,
        mask: Tensor<3>,
    ) -> Tensor<1> {
        let s = 1.0 / self.flow_scale;
        let (raw, membership) = self.head_output(grid, instruction, false);
        let target = target.mul_scalar(s);
        // The group head's membership: does the point move (> 2 px from its start by the
        // end), as a cross-entropy over the points tracked to the end, each weighted as the
        // flow loss weighs it at the last step.
        let membership_loss = membership.map(|logits| {
            let [b, t, n, _] = target.dims();
            let end = cumsum_steps(target.clone())
                .narrow(1, t - 1, 1)
                .reshape([b, n, 2]);
            let moves = end
                .powf_scalar(2.0)
                .sum_dim(2)
                .reshape([b, n])
                .greater_elem((MEMBER_PX * s).powi(2))
                .float();
            let tracked = mask.clone().narrow(1, t - 1, 1).reshape([b, n]);
            let bce = burn::tensor::activation::softplus(logits.clone(), 1.0) - moves * logits;
            (bce * tracked.clone()).sum() / tracked.sum().add_scalar(1e-6)
        });
        let (steps, displacement) = if self.cumulative {
            (steps_of(raw.clone()), raw)
        } else {
            (raw.clone(), cumsum_steps(raw))
        };
        let mask = mask.unsqueeze_dim::<4>(3);
        let count = mask.clone().sum().mul_scalar(2.0).add_scalar(1e-6);
        let masked_mse = |pred: Tensor<4>, truth: Tensor<4>| {
            ((pred - truth).powf_scalar(2.0) * mask.clone()).sum() / count.clone()
        };
        let mut loss = masked_mse(steps, target.clone());
        if self.cumulative_weight != 0.0 {
            loss = loss
                + masked_mse(displacement, cumsum_steps(target)).mul_scalar(self.cumulative_weight);
        }
        match membership_loss {
            Some(m) => loss + m.mul_scalar(self.membership_weight),
            None => loss,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn goal_head_blends_a_place_and_a_displacement() {
        let dev = Device::flex();
        // A 2×2 query grid (cells of 112 px, centres at 56 and 168) and flow_scale 56: query
        // positions about the centre are ±1. Every point: D = (3, 4), A = (0.5, 0.5).
        let row = |gate: f32| [3.0f32, 4.0, 0.5, 0.5, gate];
        let y: Vec<f32> = (0..4)
            .flat_map(|_| row(50.0))
            .chain((0..4).flat_map(|_| row(-50.0)))
            .collect();
        let y = Tensor::<4>::from_data(TensorData::new(y, [2, 1, 4, 5]), &dev);
        let out = blend_goal(y, query_positions(2, 56.0, &dev))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        // Gate open: A − p; point 0 is at (−1, −1), point 3 at (1, 1).
        assert_eq!(&out[0..2], &[1.5, 1.5]);
        assert_eq!(&out[6..8], &[-0.5, -0.5]);
        // Gate shut: D for every point.
        assert!(
            out[8..].chunks(2).all(|d| d == [3.0, 4.0]),
            "{:?}",
            &out[8..]
        );
    }

    #[test]
    fn group_head_moves_its_members_to_the_learned_place() {
        let dev = Device::flex();
        // Two points, two steps. Point 0 (at (1, 1)) is a member (mean logit 30), point 1
        // (at (5, 5)) is not (−30). Point 0's own displacements (1, 0), (2, 0) are overruled;
        // point 1 keeps its own (0, 0), (7, 7).
        let disp = Tensor::<4>::from_data(
            TensorData::new(
                vec![1.0f32, 0.0, 0.0, 0.0, 2.0, 0.0, 7.0, 7.0],
                [1, 2, 2, 2],
            ),
            &dev,
        );
        let membership =
            Tensor::<4>::from_data(TensorData::new(vec![30.0f32, -30.0], [1, 1, 2, 1]), &dev);
        let query = Tensor::<4>::from_data(
            TensorData::new(vec![1.0f32, 1.0, 5.0, 5.0], [1, 1, 2, 2]),
            &dev,
        );
        // Place (0.3, 0.1) × PLACE_SCALE = (3, 1); gate logit 10 × LOGIT_SCALE: α = 1;
        // progress logits 0: the ramp's sigmoid(−4), sigmoid(4).
        let place = Tensor::<2>::from_data(
            TensorData::new(vec![0.3f32, 0.1, 10.0, 0.0, 0.0], [1, 5]),
            &dev,
        );
        let out = group_move(disp, membership, place, query, 1.0, false)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let sig = |x: f64| 1.0 / (1.0 + (-x).exp());
        // The members' centroid: (1, 1) weighted 1 over a weight of 1 + 1e-3.
        let c = 1.0 / (1.0 + 1e-3);
        for (t, s) in [sig(-4.0), sig(4.0)].into_iter().enumerate() {
            let want = [(3.0 - c) * s, (1.0 - c) * s];
            let got = [out[t * 4] as f64, out[t * 4 + 1] as f64];
            assert!(
                (got[0] - want[0]).abs() < 1e-4 && (got[1] - want[1]).abs() < 1e-4,
                "step {t}: {got:?} vs {want:?}"
            );
        }
        assert!(out[2].abs() < 1e-4 && out[3].abs() < 1e-4, "{out:?}");
        assert!(
            (out[6] - 7.0).abs() < 1e-4 && (out[7] - 7.0).abs() < 1e-4,
            "{out:?}"
        );
    }

    #[test]
    fn at_inference_a_point_moves_with_the_group_or_on_its_own() {
        let dev = Device::flex();
        // Point 0 at (0, 0) is a member at m = 0.8 (logit ln 4), point 1 at (4, 0) is not
        // (m = 0.2, logit −ln 4); their own displacements are (1, 0) and (0, 2). Place (10, 0),
        // α = 1, one step with progress sigmoid(6·5 − 4) ≈ 1.
        let q = Tensor::<4>::from_data(
            TensorData::new(vec![0.0f32, 0.0, 4.0, 0.0], [1, 1, 2, 2]),
            &dev,
        );
        let disp = Tensor::<4>::from_data(
            TensorData::new(vec![1.0f32, 0.0, 0.0, 2.0], [1, 1, 2, 2]),
            &dev,
        );
        let l = 4f32.ln();
        let membership = Tensor::<4>::from_data(TensorData::new(vec![l, -l], [1, 1, 2, 1]), &dev);
        let place =
            Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 0.0, 10.0, 6.0], [1, 4]), &dev);
        let run = |hard| {
            group_move(
                disp.clone(),
                membership.clone(),
                place.clone(),
                q.clone(),
                1.0,
                hard,
            )
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
        };
        // The group's move: P − c, c the centroid weighted by m (0.8 at 0, 0.2 at 4).
        let c = 0.2 * 4.0 / (1.0 + 1e-3);
        let group = 10.0 - c;
        let (soft, hard) = (run(false), run(true));
        // Soft: 0.8 of the group's move and 0.2 of its own for the member; the reverse for
        // the other.
        let near = |a: f32, b: f64| (a as f64 - b).abs() < 1e-4;
        assert!(
            near(soft[0], 0.8 * group + 0.2) && near(soft[1], 0.0),
            "{soft:?}"
        );
        assert!(near(soft[2], 0.2 * group) && near(soft[3], 1.6), "{soft:?}");
        // Hard: the member moves exactly with the group, the other exactly on its own.
        assert!(near(hard[0], group) && near(hard[1], 0.0), "{hard:?}");
        assert!(near(hard[2], 0.0) && near(hard[3], 2.0), "{hard:?}");
    }

    #[test]
    fn sharpness_keeps_half_members_out_of_the_centroid() {
        let dev = Device::flex();
        // Point 0 at (0, 0) is a member (logit 30, m = 1); point 1 at (4, 0) is half one
        // (logit 0, m = 0.5). Place (10, 0), α = 1, one step with progress sigmoid(6·5 − 4):
        // point 0's displacement is P − c, c the centroid weighted by m^sharpness.
        let q = Tensor::<4>::from_data(
            TensorData::new(vec![0.0f32, 0.0, 4.0, 0.0], [1, 1, 2, 2]),
            &dev,
        );
        let membership =
            Tensor::<4>::from_data(TensorData::new(vec![30.0f32, 0.0], [1, 1, 2, 1]), &dev);
        let place =
            Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 0.0, 10.0, 6.0], [1, 4]), &dev);
        for (sharpness, weight) in [(1.0f32, 0.5f64), (4.0, 0.0625)] {
            let out = group_move(
                Tensor::zeros([1, 1, 2, 2], &dev),
                membership.clone(),
                place.clone(),
                q.clone(),
                sharpness,
                false,
            )
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
            // c = (1·0 + w·4) / (1 + w + 1e-3); the progress is 1 − 5e-12.
            let c = weight * 4.0 / (1.0 + weight + 1e-3);
            assert!(
                (out[0] as f64 - (10.0 - c)).abs() < 1e-4 && out[1].abs() < 1e-5,
                "sharpness {sharpness}: {out:?}, centroid {c}"
            );
        }
    }

    #[test]
    fn chosen_places_follow_the_members_choice() {
        let dev = Device::flex();
        // Two points, two places. Point 0 is a member (logit 30) and favours place 0 by
        // ln 3; point 1 is not (−30) and its strong vote for place 1 must not count.
        let choice = Tensor::<4>::from_data(
            TensorData::new(vec![3.0f32.ln(), 0.0, 0.0, 100.0], [1, 1, 2, 2]),
            &dev,
        );
        let membership =
            Tensor::<4>::from_data(TensorData::new(vec![30.0f32, -30.0], [1, 1, 2, 1]), &dev);
        let places = Tensor::<2>::from_data(
            TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0], [2, 4]),
            &dev,
        );
        let row = choose_place(
            choice.clone(),
            membership.clone(),
            places.clone(),
            1.0,
            false,
        )
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
        // The members' mean logits: (ln 3, 0) over a weight of 1 + 1e-3 (point 1's share,
        // 100·sigmoid(−30) ≈ 1e-11, is nothing): softmax weight of place 0 = 3^(1/1.001) /
        // (3^(1/1.001) + 1).
        let a = 3.0f64.powf(1.0 / 1.001);
        let w0 = a / (a + 1.0);
        for (j, got) in row.iter().enumerate() {
            let want = w0 * (1.0 + j as f64) + (1.0 - w0) * (5.0 + j as f64);
            assert!((*got as f64 - want).abs() < 1e-4, "{j}: {got} vs {want}");
        }
        // Hard: place 0 itself, not a blend.
        let row = choose_place(choice, membership, places, 1.0, true)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(row, vec![1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn a_hard_choice_passes_the_softmax_gradient_to_the_logits() {
        let dev = Device::flex().autodiff();
        // One member point choosing between places 0 and 1 (scalars 0 and 1) with logits
        // (0.1, 0): the row is place 0, and its gradient with respect to the logits is the
        // softmax's, (−w0·w1, w0·w1)·(p1 − p0) over the members' weight.
        let logits = Tensor::<4>::from_data(TensorData::new(vec![0.1f32, 0.0], [1, 1, 1, 2]), &dev)
            .require_grad();
        let membership = Tensor::<4>::from_data(TensorData::new(vec![30.0f32], [1, 1, 1, 1]), &dev);
        let places = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 1.0], [2, 1]), &dev);
        let row = choose_place(logits.clone(), membership, places, 1.0, true);
        assert_eq!(
            row.clone().into_data().try_to_vec::<f32>().unwrap(),
            vec![0.0]
        );
        let grads = row.sum().backward();
        let g = logits
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        // The members' mean logit is the point's over 1 + 1e-3.
        let z = 0.1f64 / 1.001;
        let w0 = z.exp() / (z.exp() + 1.0);
        let want = w0 * (1.0 - w0) / 1.001;
        assert!(
            (g[0] as f64 + want).abs() < 1e-5 && (g[1] as f64 - want).abs() < 1e-5,
            "{g:?} vs ±{want}"
        );
    }

    #[test]
    fn chosen_places_start_apart_with_the_gate_at_placed() {
        // Two places, one step, flow_scale 10: ±50 px on the x axis = ±0.5 in units of
        // PLACE_SCALE × flow_scale; the gate at α = 0.95, progress logits 0.
        let config = FlowGeneratorConfig::cpu(4)
            .with_steps(1)
            .with_group_head(Some(1.0))
            .with_group_places(Some(2));
        let net = config.init(&mut Init::new(&Device::flex(), 0));
        let v = net
            .place
            .unwrap()
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(v.len(), 8);
        let alpha = |logit: f32| 1.0 / (1.0 + (-logit * LOGIT_SCALE).exp());
        for (row, x) in v.chunks(4).zip([0.5f32, -0.5]) {
            assert!((row[0] - x).abs() < 1e-6 && row[1].abs() < 1e-6, "{v:?}");
            assert!((alpha(row[2]) - 0.95).abs() < 1e-5, "{v:?}");
            assert_eq!(row[3], 0.0);
        }
    }

    #[test]
    fn configs_saved_before_the_group_head_still_load() {
        let mut saved = serde_json::to_value(FlowGeneratorConfig::cpu(48)).unwrap();
        for field in [
            "group_head",
            "group_places",
            "group_sharpness",
            "choice_by_appearance",
            "hard_choice",
        ] {
            saved.as_object_mut().unwrap().remove(field);
        }
        let loaded: FlowGeneratorConfig = serde_json::from_value(saved).unwrap();
        assert_eq!(
            (
                loaded.group_head,
                loaded.group_places,
                loaded.group_sharpness
            ),
            (None, None, None)
        );
        assert_eq!(loaded, FlowGeneratorConfig::cpu(48));
    }

    #[test]
    fn cumulative_sums_and_differences_invert_each_other() {
        let dev = Device::flex();
        // One point, three steps: deltas (1, 0), (2, -1), (0, 4) → displacements
        // (1, 0), (3, -1), (3, 3).
        let d = Tensor::<4>::from_data(
            TensorData::new(vec![1.0f32, 0.0, 2.0, -1.0, 0.0, 4.0], [1, 3, 1, 2]),
            &dev,
        );
        let c = cumsum_steps(d.clone());
        assert_eq!(
            c.clone().into_data().try_to_vec::<f32>().unwrap(),
            vec![1.0, 0.0, 3.0, -1.0, 3.0, 3.0]
        );
        assert_eq!(
            steps_of(c).into_data().try_to_vec::<f32>().unwrap(),
            d.into_data().try_to_vec::<f32>().unwrap()
        );
    }
}
