//! The reduction policy `π′` (paper §4.3): turns a (predicted) point flow into a robot action
//! primitive — its class (push-pull, pick-place, rotate) and continuous parameters
//! `[start x, start y, end x, end y, angle]` — trained on task-agnostic robot play, so one
//! policy serves every task.
//!
//! As the authors build it: each point's flow (pixels / 200) becomes per-step unit direction
//! and log speed, with the point's grid position; the points are pooled into four image-quadrant tokens (a plain mean and a
//! motion-weighted mean, so that a small moving object is not averaged away); an image token
//! (the mean patch feature, dropped with probability 0.5 in training so the policy relies on
//! the flow) and a learnable action token join them; a 2-layer transformer (d 128, 4 heads)
//! reads the action token out into class logits and parameters. Loss = CE + λ·MSE on the
//! parameters, normalised to the table (metres / 0.3, radians / π).
//!
//! With `displacement` (the `cpu` default) each point also carries its total displacement and
//! where it ends (grid units): pooled with the motion weights these are where the moved
//! object starts and ends, which the primitive's positions follow; from unit directions and
//! log speeds alone the network must integrate 17 steps through a nonlinearity to find them.
//!
//! With `motion_token` (the `cpu` default) a seventh token carries how the moved points turn
//! ([`ReductionPolicy::motion_summary`]): the angle of the rigid motion they fit and its
//! fixed point. A rotate primitive turns the object about the pressed point, so the fixed point
//! lies on the object and is the primitive's position; a push-pull or pick-place carries it,
//! so the fixed point lies far off. Averaged into four quadrant tokens the points could not
//! show that: on the default 20 minutes of play (three splits, ~105 held-out clips each) class
//! accuracy 0.838 / 0.843 / 0.874 → 0.867 / 0.931 / 0.913, median rotation error 28–31° →
//! 11–17°, position error 5.0–5.6 → 4.5–4.7 cm; fed with the generators' flows, the
//! controller's anchor rates over the four tasks are unchanged on average (67.5% → 67.1%).
//!
//! With `image_params` (the `cpu` default since 2026-12-24) the positions are predicted in the
//! image as offsets from where the moved points start and end, and the angle as an offset from
//! their fitted turn ([`ReductionPolicy::param_base`]); the caller maps them to the table
//! through the camera model. On three play splits: positions 3.0–3.6 → 1.35–1.44 cm,
//! rotation 4.9–10.5° → 2.0–3.2°, and fed with the generators' flows with the network's own
//! positions (`--grounding network`) the anchors at hand-over rose from 35 / 37.5 / 16 / 25%
//! to 100 / 99 / 29 / 70% (carrot_bowl, reveal_block, screwdriver_rack, serve).

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::log_softmax;
use burn::tensor::{Int, Tensor, TensorData};
use reset_nn::blocks::pos_encoding::{LearnedPositionConfig, LearnedPositionEncoding};
use reset_nn::blocks::transformer::{TransformerConfig, TransformerStack};
use reset_nn::Init;

/// Number of primitive classes (push-pull, pick-place, rotate).
pub const CLASSES: usize = 3;
/// Parameters per primitive.
pub const PARAMS: usize = 5;
/// Metres per normalised position unit (half the table).
pub const POSITION_SCALE: f32 = 0.3;
/// Features of the motion token (see [`ReductionPolicy::motion_summary`]).
pub const MOTION_FEATURES: usize = 6;
/// Total path (px) above which a point counts as moved for the motion token (DESIGN:
/// moved-object points move more than 1.2 px)...
pub const MOVED_PX: f32 = 1.2;
/// ...and the share of the longest path it must also exceed. A generator's flow moves every
/// point a little (a pixel or two over 17 steps), which the absolute threshold alone counts
/// as moved: the fit then sees the whole table barely moving, and on screwdriver_rack's
/// predicted turns the policy chose push-pull 76 times of 80 (anchors at hand-over 40% →
/// 11%, with the first, 18-feature token). With 0.3 the object alone is fitted (51%); 0.5
/// drops too much of a turn (37.5%).
const MOVED_SHARE: f32 = 0.3;

/// Configuration of [`ReductionPolicy`].
#[derive(Config, Debug, PartialEq)]
pub struct ReductionConfig {
    /// Channels of the encoder's patch grid.
    pub channels: usize,
    /// Side of the query grid (points are row-major, `grid²` of them).
    #[config(default = 20)]
    pub grid: usize,
    /// Flow steps.
    #[config(default = 17)]
    pub steps: usize,
    /// Token width.
    #[config(default = 128)]
    pub d_model: usize,
    /// Attention heads.
    #[config(default = 4)]
    pub n_heads: usize,
    /// Transformer layers.
    #[config(default = 2)]
    pub n_layers: usize,
    /// Weight of the parameter regression against the classification loss.
    #[config(default = 1.0)]
    pub lambda_reg: f32,
    /// Probability of dropping the image token in training.
    #[config(default = 0.5)]
    pub image_dropout: f64,
    /// Add each point's total displacement and end position to its features (see the module
    /// docs; the authors' features are directions and speeds only).
    #[config(default = false)]
    pub displacement: bool,
    /// Give the image token, besides the mean patch feature, the patch features under the
    /// moving points (motion-weighted; query point `p` lies in patch `p` when the grids
    /// match): what kind of object moves says which primitives it allows (a bowl is dragged,
    /// not picked). The authors' token is the image alone.
    #[config(default = false)]
    pub moving_image: bool,
    /// Add a motion token: how the moved points turn (the angle of the rigid motion they fit,
    /// and where its fixed point lies; see [`ReductionPolicy::motion_summary`]). A rotate
    /// primitive turns the object about the pressed point, a push-pull or a pick-place
    /// carries it, which 4 pooled quadrant tokens cannot tell apart when a push turns the
    /// object too. `None` (off) for runs saved before the field existed.
    pub motion_token: Option<bool>,
    /// Predict the primitive's positions in image units (`[-1, 1]` across the 224-px frame,
    /// x right, y down) as offsets from where the moved points start (the start point) and
    /// end (the end point), and its angle as an offset from their fitted image-plane turn
    /// ([`ReductionPolicy::param_base`]); the caller maps them to the table through the camera
    /// model. Without it (`None`, runs saved before the field existed) the head regresses
    /// table coordinates from pooled tokens, which must learn the camera's inverse map and
    /// find a small object's centroid through four quadrant means. With it a second head
    /// regresses the positions as absolute image units, only as a training target: learning
    /// where things are, not just the offset, keeps the class head from overfitting (on one
    /// play split, class accuracy 0.879 with no position loss at all, 0.869 with offsets
    /// alone, 0.925 with absolute table coordinates).
    pub image_params: Option<bool>,
}

impl ReductionConfig {
    /// The authors' size (it is already small), with displacement features and the
    /// moving-object image token, dropped less often (0.1): what moves is what tells a lift
    /// from a slide, which a top-down flow does not; the motion token; and parameters in
    /// image units, offsets from the flow's own geometry.
    pub fn cpu(channels: usize) -> Self {
        Self::new(channels)
            .with_displacement(true)
            .with_moving_image(true)
            .with_image_dropout(0.1)
            .with_motion_token(Some(true))
            .with_image_params(Some(true))
    }

    /// The authors' size (2 layers, d 128, 4 heads).
    pub fn paper(channels: usize) -> Self {
        Self::new(channels)
    }

    /// Build with seeded parameters.
    pub fn init(&self, init: &mut Init) -> ReductionPolicy {
        let d = self.d_model;
        // Per point: direction and log speed per step, and its grid position; pooled two ways.
        let f = 2 * (3 * self.steps + 2 + if self.displacement { 4 } else { 0 });
        ReductionPolicy {
            action_token: init.normal([1, 1, d], 0.02),
            flow_proj: init.linear(f, d, true),
            image_proj: init.linear(
                if self.moving_image { 2 } else { 1 } * self.channels,
                d,
                true,
            ),
            motion_proj: self
                .motion_token
                .unwrap_or(false)
                .then(|| init.linear(MOTION_FEATURES, d, true)),
            position: LearnedPositionConfig::new(
                6 + usize::from(self.motion_token.unwrap_or(false)),
                d,
            )
            .init(init),
            layers: TransformerConfig::new(d, self.n_heads, 4 * d)
                .with_n_layers(self.n_layers)
                .init_stack(init),
            class_head: init.linear(d, CLASSES, true),
            param_head: init.linear(d, PARAMS, true),
            absolute_head: self
                .image_params
                .unwrap_or(false)
                .then(|| init.linear(d, 4, true)),
            grid: self.grid,
            lambda_reg: self.lambda_reg,
            displacement: self.displacement,
            moving_image: self.moving_image,
            image_params: self.image_params.unwrap_or(false),
        }
    }
}

/// Flow + image → primitive (see the module docs).
#[derive(Module, Debug)]
pub struct ReductionPolicy {
    /// The learnable token whose output is read.
    pub action_token: Param<Tensor<3>>,
    /// Quadrant flow features → d.
    pub flow_proj: Linear,
    /// Mean patch feature → d.
    pub image_proj: Linear,
    /// Motion summary → d (with `motion_token`).
    pub motion_proj: Option<Linear>,
    /// Positions of the 6 tokens (7 with the motion token).
    pub position: LearnedPositionEncoding,
    /// Pre-LN transformer.
    pub layers: TransformerStack,
    /// d → class logits.
    pub class_head: Linear,
    /// d → normalised parameters.
    pub param_head: Linear,
    /// d → the positions again, as absolute image units (with `image_params`; trained as an
    /// auxiliary target and not used at inference, see [`ReductionConfig::image_params`]).
    pub absolute_head: Option<Linear>,
    grid: usize,
    lambda_reg: f32,
    displacement: bool,
    moving_image: bool,
    image_params: bool,
}

/// What the policy predicts for a batch.
#[derive(Debug, Clone)]
pub struct ReductionOutput {
    /// Class logits `[B, 3]`.
    pub logits: Tensor<2>,
    /// Normalised parameters `[B, 5]`: metres / 0.3 and radians / π on the table, or, for a
    /// policy with [`ReductionConfig::image_params`], image units and image-plane radians / π.
    pub params: Tensor<2>,
    /// The auxiliary absolute positions `[B, 4]` (image units) of a policy with
    /// [`ReductionConfig::image_params`]; `None` otherwise.
    pub absolute: Option<Tensor<2>>,
}

impl ReductionOutput {
    /// Both outputs on the host: logits `B·3` and normalised parameters `B·5`, row-major
    /// (empty if a tensor cannot be read as f32).
    pub fn into_vecs(self) -> (Vec<f32>, Vec<f32>) {
        let read = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap_or_default();
        (read(self.logits), read(self.params))
    }
}

/// The predicted class index of one row of logits (the last of equal maxima; 0 if empty).
pub fn class_of(logits: &[f32]) -> usize {
    (0..logits.len())
        .max_by(|&a, &b| logits[a].total_cmp(&logits[b]))
        .unwrap_or(0)
}

impl ReductionPolicy {
    /// Per-point flow features: for each step, unit direction and `ln(1 + speed)` of the
    /// flow / 200, then the point's grid position in [-1, 1] (`[B, T, N, 2]` px →
    /// `[B, N, 3T + 2]`; the position is what locates the motion once pooled) and, with
    /// `displacement`, its total displacement and end position in grid units (`[B, N, 3T +
    /// 6]`); and each point's total path length (`[B, N]`, px) for weighting.
    fn point_features(flow: Tensor<4>, grid: usize, displacement: bool) -> (Tensor<3>, Tensor<2>) {
        let [b, t, n, _] = flow.dims();
        let g = grid.max(1);
        let coords: Vec<f32> = (0..n)
            .flat_map(|p| {
                let (row, col) = ((p / g) as f32, (p % g) as f32);
                let s = 2.0 / g as f32;
                [(col + 0.5) * s - 1.0, (row + 0.5) * s - 1.0]
            })
            .collect();
        let coords = Tensor::<2>::from_data(TensorData::new(coords, [n, 2]), &flow.device())
            .unsqueeze_dim::<3>(0)
            .repeat_dim(0, b);
        // Total displacement in grid units (the 224-px image spans 2): [B, N, 2].
        let total =
            displacement.then(|| flow.clone().sum_dim(1).reshape([b, n, 2]).div_scalar(112.0));
        let f = flow.div_scalar(200.0);
        let speed = f.clone().powf_scalar(2.0).sum_dim(3).sqrt(); // [B, T, N, 1]
        let dir = f / speed.clone().add_scalar(1e-6);
        let logs = speed.clone().add_scalar(1.0).log();
        let feats = Tensor::cat(vec![dir, logs], 3) // [B, T, N, 3]
            .swap_dims(1, 2)
            .reshape([b, n, 3 * t]);
        let feats = match total {
            Some(total) => {
                let end = coords.clone() + total.clone();
                Tensor::cat(vec![feats, coords, total, end], 2)
            }
            None => Tensor::cat(vec![feats, coords], 2),
        };
        let path = speed.sum_dim(1).reshape([b, n]).mul_scalar(200.0);
        (feats, path)
    }

    /// Shapes: `flow [B, T, N, 2]` (px, N = grid²), `image [B, H_p, W_p, C]`, `keep_image
    /// [B]` (1 keeps, 0 drops the image token) → logits `[B, 3]`, params `[B, 5]`.
    pub fn forward(
        &self,
        flow: Tensor<4>,
        image: Tensor<4>,
        keep_image: Tensor<1>,
    ) -> ReductionOutput {
        let [b, _, n, _] = flow.dims();
        let device = flow.device();
        let (feats, path) = Self::point_features(flow.clone(), self.grid, self.displacement);
        // Quadrant membership [N, 4] of the row-major grid.
        let g = self.grid;
        let mut member = vec![0.0f32; n * 4];
        for p in 0..n.min(g * g) {
            let (row, col) = (p / g, p % g);
            member[p * 4 + usize::from(row >= g / 2) * 2 + usize::from(col >= g / 2)] = 1.0;
        }
        let member = Tensor::<2>::from_data(TensorData::new(member, [n, 4]), &device);
        // Plain mean per quadrant: [B, F, N] × [N, 4] / count → [B, 4, F].
        let counts = member.clone().sum_dim(0).clamp_min(1.0); // [1, 4]
        let ft = feats.clone().swap_dims(1, 2); // [B, F, N], F = 3T + 2 (+ 4)
        let mean = ft.clone().matmul(member.clone().unsqueeze_dim::<3>(0))
            / counts.clone().unsqueeze_dim::<3>(0);
        // Motion-weighted mean: weights = path length.
        let w = path.clone().unsqueeze_dim::<3>(2) * member.unsqueeze_dim::<3>(0); // [B, N, 4]
        let wsum = w.clone().sum_dim(1).add_scalar(1e-6); // [B, 1, 4]
        let weighted = ft.matmul(w) / wsum;
        let quadrants = Tensor::cat(vec![mean, weighted], 1).swap_dims(1, 2); // [B, 4, 2F]
        let flow_tokens = self.flow_proj.forward(quadrants); // [B, 4, d]
        let [_, hp, wp, c] = image.dims();
        let cells = image.reshape([b, hp * wp, c]);
        let mean_image = cells.clone().mean_dim(1); // [B, 1, C]
        let pooled = if self.moving_image {
            // Motion-weighted patch features [B, 1, N] × [B, N, C] (the plain mean when the
            // patch grid is not the query grid; zero when nothing moves).
            let moving = if hp * wp == n {
                let w = path.unsqueeze_dim::<3>(1); // [B, 1, N]
                let total = w.clone().sum_dim(2).add_scalar(1e-6);
                w.matmul(cells) / total
            } else {
                mean_image.clone()
            };
            Tensor::cat(vec![mean_image, moving], 2) // [B, 1, 2C]
        } else {
            mean_image
        };
        let image_token = self.image_proj.forward(pooled) * keep_image.reshape([b, 1, 1]);
        let d = flow_tokens.dims()[2];
        let action = self.action_token.val().repeat_dim(0, b);
        let mut tokens = vec![action, flow_tokens, image_token];
        // One rigid fit serves the motion token and the parameters' base.
        let fit = (self.motion_proj.is_some() || self.image_params)
            .then(|| RigidFit::of(flow, self.grid));
        if let (Some(proj), Some(fit)) = (&self.motion_proj, &fit) {
            tokens.push(proj.forward(Self::summary_of(fit)));
        }
        let x = Tensor::cat(tokens, 1); // [B, 6 or 7, d]
        let x = self.layers.forward(self.position.forward(x));
        let a = x.narrow(1, 0, 1).reshape([b, d]);
        let params = self.param_head.forward(a.clone());
        let params = match (&fit, self.image_params) {
            (Some(fit), true) => params + Self::base_of(fit),
            _ => params,
        };
        ReductionOutput {
            absolute: self.absolute_head.as_ref().map(|h| h.forward(a.clone())),
            logits: self.class_head.forward(a),
            params,
        }
    }

    /// Whether [`ReductionOutput::params`] are in image units (see
    /// [`ReductionConfig::image_params`]).
    pub fn image_params(&self) -> bool {
        self.image_params
    }

    /// Where the image-unit parameters are offsets from (`[B, T, N, 2]` px → `[B, 5]`): the
    /// moved points' centroid where they start and where they end (image units, `px / 112 −
    /// 1`), and their fitted turn in the image plane / π, as [`ReductionPolicy::motion_summary`]
    /// fits it. A primitive acts on the object it moves, so its start lies near the moved
    /// points' start and its end near their end; what is left to learn is where on the object
    /// play takes hold. When nothing moves the centroids are the frame's centre.
    pub fn param_base(flow: Tensor<4>, grid: usize) -> Tensor<2> {
        Self::base_of(&RigidFit::of(flow, grid))
    }

    /// [`ReductionPolicy::param_base`] of a fitted motion.
    fn base_of(fit: &RigidFit) -> Tensor<2> {
        let [b, _, _] = fit.a.dims();
        // A phantom point at the centre of weight 1e-3: the centroid of nothing moved.
        let centroid = |x: Tensor<3>| {
            ((x * fit.w.clone()).sum_dim(1).add_scalar(112.0 * 1e-3))
                / fit.w.clone().sum_dim(1).add_scalar(1e-3)
        };
        let start = centroid(fit.q.clone()).div_scalar(112.0).sub_scalar(1.0);
        let end = centroid(fit.end.clone()).div_scalar(112.0).sub_scalar(1.0);
        Tensor::cat(vec![start, end, fit.turn_over_pi()], 2).reshape([b, PARAMS])
    }

    /// How the moved points turn, as [`MOTION_FEATURES`] numbers (`[B, T, N, 2]` px →
    /// `[B, 1, 6]`). Points whose path exceeds [`MOVED_PX`] and [`MOVED_SHARE`] of the
    /// longest path are the moved ones; from their grid positions `q` (start) and
    /// `e = q + Σ flow` (end), Procrustes in closed form (`cos θ, sin θ ∝ Σ (q−a)·(e−b),
    /// Σ (q−a)×(e−b)` about the centroids `a`, `b`) gives the rotation, and the motion's fixed
    /// point lies at `a + v`, `v = (I − R)⁻¹ (b − a)`: on the object for a rotate (the pressed
    /// point), far off for a push or a carry, even one that turns the object a little. The
    /// features: `θ / π`, `sin θ`, `1 − cos θ`, `v / (|v| + 20 px)` and `ln(1 + |v| / 20 px)`.
    /// Nothing moved: no turn, `v = 0`.
    ///
    /// Only how the object turns, not where it goes: with the translation, centroids, fixed
    /// point, the fit's residual, the moved share and the straightness also in the token
    /// (18 features), held-out play came out a little better (class accuracy 0.917 against
    /// 0.904 on three splits), but fed with reveal_block's predicted flows the policy slid the
    /// cup instead of lifting it on half the OOD starts (anchors at hand-over 97.5% → 67.5%):
    /// in play a slide and a lift of the same object translate alike, and the motion's finer
    /// cues there (how straight, how rigid) are not what a generator's flow shows.
    pub fn motion_summary(flow: Tensor<4>, grid: usize) -> Tensor<3> {
        Self::summary_of(&RigidFit::of(flow, grid))
    }

    /// [`ReductionPolicy::motion_summary`] of a fitted motion.
    fn summary_of(fit: &RigidFit) -> Tensor<3> {
        let (a, bc, cos, sin) = (
            fit.a.clone(),
            fit.bc.clone(),
            fit.cos.clone(),
            fit.sin.clone(),
        );
        let x = |t: &Tensor<3>| t.clone().narrow(2, 0, 1);
        let y = |t: &Tensor<3>| t.clone().narrow(2, 1, 1);
        let t = bc - a;
        // v = (I − R)⁻¹ t = t / 2 + cot(θ/2) / 2 · (−t_y, t_x), with cot(θ/2) = (1 + cos θ) /
        // sin θ and sin θ kept 1e-4 from zero (its sign kept), so that a slide's fixed point
        // lies far off rather than at 0 / 0.
        let sign = sin
            .clone()
            .greater_equal_elem(0.0)
            .float()
            .mul_scalar(2.0)
            .sub_scalar(1.0);
        let cot = cos.clone().add_scalar(1.0) / (sin.clone() + sign.mul_scalar(1e-4));
        let vx = (x(&t) - cot.clone() * y(&t)).mul_scalar(0.5);
        let vy = (y(&t) + cot * x(&t)).mul_scalar(0.5);
        let vlen = (vx.clone().powf_scalar(2.0) + vy.clone().powf_scalar(2.0)).sqrt();
        let squash = vlen.clone().add_scalar(20.0);
        let theta = fit.turn_over_pi();
        Tensor::cat(
            vec![
                theta,
                sin,
                cos.neg().add_scalar(1.0),
                vx / squash.clone(),
                vy / squash,
                vlen.div_scalar(20.0).add_scalar(1.0).log(),
            ],
            2,
        )
    }

    /// Cross-entropy on `classes [B]` + λ·MSE on normalised `params [B, 5]`, and with
    /// [`ReductionConfig::image_params`] + λ·MSE of the auxiliary absolute positions on the
    /// same targets' first four.
    pub fn loss(
        &self,
        out: &ReductionOutput,
        classes: Tensor<1, Int>,
        params: Tensor<2>,
    ) -> Tensor<1> {
        let auxiliary = out.absolute.clone().map(|abs| {
            (abs - params.clone().narrow(1, 0, 4))
                .powf_scalar(2.0)
                .mean()
                .mul_scalar(self.lambda_reg)
        });
        let main = primitive_loss(out, classes, params, self.lambda_reg);
        match auxiliary {
            Some(aux) => main + aux,
            None => main,
        }
    }

    /// Parameters in world units (metres, radians) → the network's normalised targets.
    pub fn normalize_params(p: [f32; 5]) -> [f32; 5] {
        let s = POSITION_SCALE;
        [
            p[0] / s,
            p[1] / s,
            p[2] / s,
            p[3] / s,
            p[4] / std::f32::consts::PI,
        ]
    }

    /// The inverse of [`ReductionPolicy::normalize_params`].
    pub fn denormalize_params(p: [f32; 5]) -> [f32; 5] {
        let s = POSITION_SCALE;
        [
            p[0] * s,
            p[1] * s,
            p[2] * s,
            p[3] * s,
            p[4] * std::f32::consts::PI,
        ]
    }
}

/// The rigid motion that a flow's moved points fit (all in px, image frame), shared by
/// [`ReductionPolicy::motion_summary`] and [`ReductionPolicy::param_base`].
struct RigidFit {
    /// Moved-point weights `[B, N, 1]` (1 moved, 0 not).
    w: Tensor<3>,
    /// Grid query positions `[B, N, 2]`.
    q: Tensor<3>,
    /// Where each point ends, `q + Σ flow`, `[B, N, 2]`.
    end: Tensor<3>,
    /// Centroids of the moved points' starts and ends `[B, 1, 2]`.
    a: Tensor<3>,
    bc: Tensor<3>,
    /// cos θ and sin θ of the fitted turn `[B, 1, 1]`.
    cos: Tensor<3>,
    sin: Tensor<3>,
}

impl RigidFit {
    /// Points whose path exceeds [`MOVED_PX`] and [`MOVED_SHARE`] of the longest path are the
    /// moved ones; Procrustes in closed form about their centroids (`[B, T, N, 2]` px).
    fn of(flow: Tensor<4>, grid: usize) -> Self {
        let [b, _, n, _] = flow.dims();
        let device = flow.device();
        let g = grid.max(1);
        let cell = 224.0 / g as f32;
        let coords: Vec<f32> = (0..n)
            .flat_map(|p| {
                let (row, col) = ((p / g) as f32, (p % g) as f32);
                [(col + 0.5) * cell, (row + 0.5) * cell]
            })
            .collect();
        let q = Tensor::<2>::from_data(TensorData::new(coords, [n, 2]), &device)
            .unsqueeze_dim::<3>(0)
            .repeat_dim(0, b); // [B, N, 2] px
        let total = flow.clone().sum_dim(1).reshape([b, n, 2]); // [B, N, 2] px
        let path = flow
            .powf_scalar(2.0)
            .sum_dim(3)
            .sqrt()
            .sum_dim(1)
            .reshape([b, n, 1]); // [B, N, 1] px
        let cut = path
            .clone()
            .max_dim(1)
            .mul_scalar(MOVED_SHARE)
            .clamp_min(MOVED_PX); // [B, 1, 1]
        let w = path.greater(cut.repeat_dim(1, n)).float(); // [B, N, 1]
        let wsum = w.clone().sum_dim(1).add_scalar(1e-6); // [B, 1, 1]
        let centroid = |x: Tensor<3>| (x * w.clone()).sum_dim(1) / wsum.clone(); // [B, 1, 2]
        let end = q.clone() + total;
        let (a, bc) = (centroid(q.clone()), centroid(end.clone()));
        let qa = q.clone() - a.clone();
        let eb = end.clone() - bc.clone();
        let x = |t: &Tensor<3>| t.clone().narrow(2, 0, 1);
        let y = |t: &Tensor<3>| t.clone().narrow(2, 1, 1);
        let wsum_of = |t: Tensor<3>| (t * w.clone()).sum_dim(1); // [B, 1, 1]
        let dot = wsum_of(x(&qa) * x(&eb) + y(&qa) * y(&eb)).add_scalar(1e-3);
        let cross = wsum_of(x(&qa) * y(&eb) - y(&qa) * x(&eb));
        let r = (dot.clone().powf_scalar(2.0) + cross.clone().powf_scalar(2.0)).sqrt();
        let (cos, sin) = (dot / r.clone(), cross / r);
        Self {
            w,
            q,
            end,
            a,
            bc,
            cos,
            sin,
        }
    }
    /// The fitted turn θ / π, `[B, 1, 1]` (image plane).
    fn turn_over_pi(&self) -> Tensor<3> {
        self.sin
            .clone()
            .atan2(self.cos.clone())
            .div_scalar(std::f32::consts::PI)
    }
}

/// Cross-entropy of `out.logits` on `classes [B]` + `lambda_reg`·MSE of `out.params` on
/// normalised `params [B, 5]`: the loss of every network that predicts a primitive.
pub fn primitive_loss(
    out: &ReductionOutput,
    classes: Tensor<1, Int>,
    params: Tensor<2>,
    lambda_reg: f32,
) -> Tensor<1> {
    let [b, k] = out.logits.dims();
    let onehot = classes.one_hot::<2>(k).float();
    let ce = (log_softmax(out.logits.clone(), 1) * onehot)
        .sum()
        .div_scalar(-(b as f32));
    let mse = (out.params.clone() - params).powf_scalar(2.0).mean();
    ce + mse.mul_scalar(lambda_reg)
}
