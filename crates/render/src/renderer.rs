//! Draws a scene from above: textured table, objects in z-order with soft shadows, then the
//! robot arm and gripper or the human forearm and hand. Anti-aliased, any image size, exact
//! camera mapping ([`Camera`]), optional colour/lighting jitter ([`Jitter`]).

use crate::camera::Camera;
use crate::texture::{object_texture, table_texture, TEXEL, TEX_SIZE};
use reset_sim::geometry::{Pose, Shape};
use reset_sim::scene::{Embodiment, Hold, Manipulator, ROBOT_BASE};
use reset_sim::task::screwdriver_rack::{SLOT_LOCAL, TOOL_SLOTS};
use reset_sim::{Object, ObjectKind, Scene, SimRng};
use tiny_skia::{
    FillRule, FilterQuality, LineCap, Paint, Path, PathBuilder, Pattern, Pixmap, SpreadMode,
    Stroke, Transform,
};

/// An RGB image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl Frame {
    pub fn pixel(&self, col: u32, row: u32) -> [u8; 3] {
        let i = ((row * self.width + col) * 3) as usize;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}

/// Photometric variation: per-channel gain, brightness, contrast and a linear light gradient.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jitter {
    pub gain: [f32; 3],
    pub brightness: f32,
    pub contrast: f32,
    /// Relative brightness change from image centre to the right / bottom edge.
    pub gradient: (f32, f32),
}

impl Jitter {
    pub const NONE: Jitter = Jitter {
        gain: [1.0; 3],
        brightness: 0.0,
        contrast: 1.0,
        gradient: (0.0, 0.0),
    };

    /// Random jitter; `strength` 1.0 is a typical lab-lighting range.
    pub fn sample(rng: &mut SimRng, strength: f32) -> Self {
        let s = strength.max(0.0);
        Self {
            gain: [
                1.0 + rng.sym(0.08 * s),
                1.0 + rng.sym(0.08 * s),
                1.0 + rng.sym(0.08 * s),
            ],
            brightness: rng.sym(20.0 * s),
            contrast: 1.0 + rng.sym(0.15 * s),
            gradient: (rng.sym(0.15 * s), rng.sym(0.15 * s)),
        }
    }

    fn is_none(&self) -> bool {
        *self == Jitter::NONE
    }
}

/// Renders scenes at one image size. Reuse it: the table and textures are prepared once.
pub struct Renderer {
    camera: Camera,
    jitter: Jitter,
    background: Pixmap,
    canvas: Pixmap,
    /// Table plus every object that is not carried, cached while none of them moves (most
    /// steps only the arm and what it carries move).
    static_layer: Pixmap,
    static_key: Vec<u32>,
    textures: Vec<Pixmap>,
    /// Per-pixel light factor of the jitter gradient (empty without jitter).
    light: Vec<f32>,
    /// When set, every fill and stroke uses this flat colour (object-id rendering).
    flat: Option<[u8; 3]>,
}

/// What a pixel of the object-id buffer shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelOwner {
    Table,
    Object(reset_sim::ObjectId),
    /// The robot arm and gripper, or the human forearm and hand.
    Manipulator,
}

const MANIPULATOR_CODE: u32 = 0xFFFF;

/// The robot gripper as drawn, for readers of the video (`reset_tracks::gripper`): its two
/// fingers' colour, and their centres' distance from the gripper's centre (metres) open, and
/// pressing down (pushing, dragging, turning). Holding an object they stand at its half-width
/// plus [`GRIPPER_GRASP_CLEARANCE`], at most [`GRIPPER_MAX_HOLD_HALF_WIDTH`] of it.
pub const GRIPPER_FINGER_RGB: [u8; 3] = [230, 120, 20];
/// Widths (m) the robot's two arm links are drawn with (base → elbow, elbow → wrist), for
/// readers that mask the robot out of an image.
pub const ROBOT_LINK_WIDTHS: [f32; 2] = [0.05, 0.036];
/// Extra width (m) of the dark outline stroked under each arm link.
pub const ROBOT_LINK_OUTLINE: f32 = 0.004;
/// Finger offset of the open gripper (m). Wider than any hold seen at the lift height (the
/// widest, 0.034 m, shows 11% wider up there), so that a reader of the video tells open from
/// holding by the fingers' separation.
pub const GRIPPER_OPEN_OFFSET: f32 = 0.044;
/// Finger offset of the gripper pressing down (m).
pub const GRIPPER_PRESS_OFFSET: f32 = 0.012;
/// Finger gap left on each side of a held object (m).
pub const GRIPPER_GRASP_CLEARANCE: f32 = 0.004;
/// The widest half-width the fingers close on (m).
pub const GRIPPER_MAX_HOLD_HALF_WIDTH: f32 = 0.03;
/// Half-extents (m) of one finger: along the gripper's x axis and across it.
pub const GRIPPER_FINGER_HALF: [f32; 2] = [0.02, 0.0045];

fn encode_id(code: u32) -> [u8; 3] {
    [(code & 0xFF) as u8, ((code >> 8) & 0xFF) as u8, 0]
}

fn flat_paint(c: [u8; 3]) -> Paint<'static> {
    let mut p = Paint {
        anti_alias: false,
        ..Paint::default()
    };
    p.set_color_rgba8(c[0], c[1], c[2], 255);
    p
}

/// The outline an object is seen with from above (what `render` fills first for it).
fn silhouette(o: &Object) -> Path {
    match o.kind {
        ObjectKind::Carrot => carrot_body(),
        ObjectKind::Banana => banana_body(),
        _ => footprint(&o.spec.shape),
    }
}

fn pose_ts(p: &Pose) -> Transform {
    let (s, c) = p.theta.sin_cos();
    Transform::from_row(c, s, -s, c, p.x, p.y)
}

fn solid(c: [u8; 3], alpha: u8) -> Paint<'static> {
    let mut p = Paint {
        anti_alias: true,
        ..Paint::default()
    };
    p.set_color_rgba8(c[0], c[1], c[2], alpha);
    p
}

fn shade(c: [u8; 3], k: f32) -> [u8; 3] {
    c.map(|v| (v as f32 * k).clamp(0.0, 255.0) as u8)
}

fn circle(x: f32, y: f32, r: f32) -> Path {
    PathBuilder::from_circle(x, y, r).expect("positive radius")
}

fn rect(cx: f32, cy: f32, hx: f32, hy: f32) -> Path {
    PathBuilder::from_rect(
        tiny_skia::Rect::from_ltrb(cx - hx, cy - hy, cx + hx, cy + hy).expect("positive size"),
    )
}

fn rounded_rect(cx: f32, cy: f32, hx: f32, hy: f32, r: f32) -> Path {
    let r = r.min(hx).min(hy);
    let (l, t, rt, b) = (cx - hx, cy - hy, cx + hx, cy + hy);
    let k = 0.552 * r;
    let mut pb = PathBuilder::new();
    pb.move_to(l + r, t);
    pb.line_to(rt - r, t);
    pb.cubic_to(rt - r + k, t, rt, t + r - k, rt, t + r);
    pb.line_to(rt, b - r);
    pb.cubic_to(rt, b - r + k, rt - r + k, b, rt - r, b);
    pb.line_to(l + r, b);
    pb.cubic_to(l + r - k, b, l, b - r + k, l, b - r);
    pb.line_to(l, t + r);
    pb.cubic_to(l, t + r - k, l + r - k, t, l + r, t);
    pb.close();
    pb.finish().expect("closed path")
}

fn capsule(half_len: f32, r: f32) -> Path {
    rounded_rect(0.0, 0.0, half_len + r, r, r)
}

fn polygon(points: &[(f32, f32)]) -> Path {
    let mut pb = PathBuilder::new();
    pb.move_to(points[0].0, points[0].1);
    for &(x, y) in &points[1..] {
        pb.line_to(x, y);
    }
    pb.close();
    pb.finish().expect("polygon with at least three points")
}

fn segment(a: (f32, f32), b: (f32, f32)) -> Path {
    let mut pb = PathBuilder::new();
    pb.move_to(a.0, a.1);
    pb.line_to(b.0, b.1);
    pb.finish().expect("two-point path")
}

fn footprint(shape: &Shape) -> Path {
    match *shape {
        Shape::Disc { r } => circle(0.0, 0.0, r),
        Shape::Rect { hx, hy } => rounded_rect(0.0, 0.0, hx, hy, 0.004),
        Shape::Capsule { half_len, r } => capsule(half_len, r),
    }
}

/// The carrot: a tapered body along +x (tip) with leaves at the thick end (−x).
fn carrot_body() -> Path {
    polygon(&[
        (-0.045, 0.014),
        (-0.02, 0.0135),
        (0.02, 0.008),
        (0.055, 0.0015),
        (0.056, -0.0015),
        (0.02, -0.008),
        (-0.02, -0.0135),
        (-0.045, -0.014),
        (-0.048, 0.0),
    ])
}

/// The banana: a crescent along x.
fn banana_body() -> Path {
    let mut pb = PathBuilder::new();
    pb.move_to(-0.058, 0.006);
    pb.quad_to(0.0, -0.03, 0.058, 0.006);
    pb.line_to(0.056, 0.012);
    pb.quad_to(0.0, 0.0, -0.056, 0.012);
    pb.close();
    pb.finish().expect("closed path")
}

impl Renderer {
    pub fn new(width: u32, height: u32) -> Self {
        Self::with_jitter(width, height, Jitter::NONE)
    }

    pub fn with_jitter(width: u32, height: u32, jitter: Jitter) -> Self {
        let camera = Camera::new(width.max(1), height.max(1));
        let (w, h) = (camera.width, camera.height);
        let mut background = Pixmap::new(w, h).expect("non-zero image size");
        let table = table_texture();
        // Wood fixed to the table: the pattern is laid in world coordinates.
        let ts = camera.transform();
        let pattern = Pattern::new(
            table.as_ref(),
            SpreadMode::Repeat,
            FilterQuality::Bilinear,
            1.0,
            Transform::from_scale(0.004, 0.004),
        );
        let paint = Paint {
            shader: pattern,
            anti_alias: false,
            ..Paint::default()
        };
        let v = camera.view;
        background.fill_path(
            &rect(
                v.center().0,
                v.center().1,
                v.width() / 2.0,
                v.height() / 2.0,
            ),
            &paint,
            FillRule::Winding,
            ts,
            None,
        );
        let textures = ObjectKind::ALL.iter().map(|&k| object_texture(k)).collect();
        let light = if jitter.is_none() {
            Vec::new()
        } else {
            let mut l = Vec::with_capacity((w * h) as usize);
            for row in 0..h {
                for col in 0..w {
                    let u = (col as f32 + 0.5) / w as f32 - 0.5;
                    let vv = (row as f32 + 0.5) / h as f32 - 0.5;
                    l.push(1.0 + 2.0 * (jitter.gradient.0 * u + jitter.gradient.1 * vv));
                }
            }
            l
        };
        let canvas = background.clone();
        let static_layer = background.clone();
        Self {
            camera,
            jitter,
            background,
            canvas,
            static_layer,
            static_key: Vec::new(),
            textures,
            light,
            flat: None,
        }
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Render the scene into a new frame.
    pub fn render(&mut self, scene: &Scene) -> Frame {
        let mut f = Frame {
            width: self.camera.width,
            height: self.camera.height,
            rgb: Vec::new(),
        };
        self.render_into(scene, &mut f.rgb);
        f
    }

    /// Render into `rgb` (resized to W×H×3), reusing its allocation.
    pub fn render_into(&mut self, scene: &Scene, rgb: &mut Vec<u8>) {
        let cam = self.camera.transform();
        let order = scene.draw_order();
        let visible: Vec<_> = order
            .iter()
            .copied()
            .filter(|&id| !scene.is_hidden(id))
            .collect();
        // What the static layer depends on: the visible, uncarried objects and their poses.
        let mut key = Vec::with_capacity(visible.len() * 4);
        for &id in visible.iter().filter(|&&id| !scene.is_carried(id)) {
            let p = scene.object(id).pose;
            key.extend([id as u32, p.x.to_bits(), p.y.to_bits(), p.theta.to_bits()]);
        }
        if key != self.static_key || self.static_key.is_empty() {
            self.canvas
                .data_mut()
                .copy_from_slice(self.background.data());
            for &id in visible.iter().filter(|&&id| !scene.is_carried(id)) {
                self.draw_object(scene.object(id), cam, 0.0);
            }
            self.static_layer
                .data_mut()
                .copy_from_slice(self.canvas.data());
            self.static_key = key;
        } else {
            self.canvas
                .data_mut()
                .copy_from_slice(self.static_layer.data());
        }
        for &id in visible.iter().filter(|&&id| scene.is_carried(id)) {
            self.draw_object(scene.object(id), cam, scene.object_height(id));
        }
        self.draw_manipulator(scene, cam);
        self.finish(rgb);
    }

    fn texture_paint(tex: &Pixmap) -> Paint<'_> {
        let s = TEXEL;
        let pattern = Pattern::new(
            tex.as_ref(),
            SpreadMode::Repeat,
            FilterQuality::Bilinear,
            1.0,
            Transform::from_row(
                s,
                0.0,
                0.0,
                s,
                -s * TEX_SIZE as f32 / 2.0,
                -s * TEX_SIZE as f32 / 2.0,
            ),
        );
        Paint {
            shader: pattern,
            anti_alias: true,
            ..Paint::default()
        }
    }

    fn fill(&mut self, path: &Path, paint: &Paint, ts: Transform) {
        match self.flat {
            Some(c) => self
                .canvas
                .fill_path(path, &flat_paint(c), FillRule::Winding, ts, None),
            None => self
                .canvas
                .fill_path(path, paint, FillRule::Winding, ts, None),
        }
    }

    fn stroke(&mut self, path: &Path, color: [u8; 3], width: f32, ts: Transform) {
        let stroke = Stroke {
            width,
            line_cap: LineCap::Round,
            ..Stroke::default()
        };
        let paint = match self.flat {
            Some(c) => flat_paint(c),
            None => solid(color, 255),
        };
        self.canvas.stroke_path(path, &paint, &stroke, ts, None);
    }

    /// The object-id buffer of a scene: for every pixel, what is seen there from above.
    /// Drawn with the same geometry as [`Renderer::render`] (object silhouettes in z-order,
    /// then the manipulator), without anti-aliasing. Ground-truth point tracks use it for
    /// visibility.
    pub fn render_ids(&mut self, scene: &Scene) -> Vec<PixelOwner> {
        let cam = self.camera.transform();
        let saved = std::mem::replace(
            &mut self.canvas,
            Pixmap::new(self.camera.width, self.camera.height).expect("non-zero size"),
        );
        for id in scene.draw_order() {
            if scene.is_hidden(id) {
                continue;
            }
            let o = scene.object(id);
            let body_cam = self.camera.transform_at(scene.object_height(id));
            let ts = body_cam.pre_concat(pose_ts(&o.pose));
            self.canvas.fill_path(
                &silhouette(o),
                &flat_paint(encode_id(id as u32 + 1)),
                FillRule::Winding,
                ts,
                None,
            );
        }
        self.flat = Some(encode_id(MANIPULATOR_CODE));
        self.draw_manipulator(scene, cam);
        self.flat = None;
        let ids = std::mem::replace(&mut self.canvas, saved);
        ids.pixels()
            .iter()
            .map(|p| match p.red() as u32 | (p.green() as u32) << 8 {
                0 => PixelOwner::Table,
                MANIPULATOR_CODE => PixelOwner::Manipulator,
                code => PixelOwner::Object(code as usize - 1),
            })
            .collect()
    }

    /// Draw `o`, `height` above the table (`cam` maps the table plane).
    fn draw_object(&mut self, o: &Object, cam: Transform, height: f32) {
        let kind = o.kind;
        let c = o.spec.color;
        // A carried object up at the lift height (the hand is moving it) is drawn there,
        // nearer the lens; its shadow stays on the table.
        let lifted = height > 0.0;
        let body_cam = if lifted {
            self.camera.transform_at(height)
        } else {
            cam
        };
        let ts = body_cam.pre_concat(pose_ts(&o.pose));
        // Soft shadow toward the lower right, longer for tall or lifted objects.
        if o.spec.height > 0.0 {
            let off = 0.12 * o.spec.height + if lifted { 0.02 } else { 0.0 };
            let shadow_ts = cam.pre_translate(off, -off).pre_concat(pose_ts(&o.pose));
            let path = silhouette(o);
            self.fill(&path, &solid([30, 20, 10], 60), shadow_ts);
        }
        // The texture shader borrows `textures` while we draw on `canvas`: disjoint fields.
        let tex = Self::texture_paint(&self.textures[kind as usize]);
        let canvas = &mut self.canvas;
        let fill = |canvas: &mut Pixmap, path: &Path, paint: &Paint, t: Transform| {
            canvas.fill_path(path, paint, FillRule::Winding, t, None)
        };
        let line = |canvas: &mut Pixmap, path: &Path, col: [u8; 3], w: f32, t: Transform| {
            let stroke = Stroke {
                width: w,
                line_cap: LineCap::Round,
                ..Stroke::default()
            };
            canvas.stroke_path(path, &solid(col, 255), &stroke, t, None)
        };
        match kind {
            ObjectKind::Carrot => {
                let body = carrot_body();
                fill(canvas, &body, &tex, ts);
                for a in [-0.5f32, 0.0, 0.5] {
                    let leaf = segment(
                        (-0.045, 0.0),
                        (-0.07, 0.018 * a.signum() * a.abs().sqrt() * 1.6),
                    );
                    line(canvas, &leaf, [60, 150, 50], 0.006, ts);
                }
                line(canvas, &body, shade(c, 0.7), 0.0015, ts);
            }
            ObjectKind::Bowl => {
                let r = o.spec.shape.bounding_radius();
                fill(canvas, &circle(0.0, 0.0, r), &tex, ts);
                fill(
                    canvas,
                    &circle(0.0, 0.0, 0.8 * r),
                    &solid(shade(c, 0.7), 70),
                    ts,
                );
                fill(
                    canvas,
                    &circle(0.004, -0.004, 0.55 * r),
                    &solid(shade(c, 0.85), 50),
                    ts,
                );
                line(canvas, &circle(0.0, 0.0, r), shade(c, 0.6), 0.002, ts);
                line(
                    canvas,
                    &circle(0.0, 0.0, 0.8 * r),
                    shade(c, 0.7),
                    0.0015,
                    ts,
                );
            }
            ObjectKind::Block => {
                fill(canvas, &rounded_rect(0.0, 0.0, 0.02, 0.02, 0.003), &tex, ts);
                fill(
                    canvas,
                    &circle(0.0, 0.0, 0.006),
                    &solid([240, 240, 240], 255),
                    ts,
                );
                line(
                    canvas,
                    &rounded_rect(0.0, 0.0, 0.02, 0.02, 0.003),
                    shade(c, 0.55),
                    0.0015,
                    ts,
                );
            }
            ObjectKind::Cup => {
                let r = 0.038;
                fill(
                    canvas,
                    &rect(r + 0.006, 0.0, 0.009, 0.006),
                    &solid(shade(c, 0.8), 255),
                    ts,
                );
                fill(canvas, &circle(0.0, 0.0, r), &tex, ts);
                fill(
                    canvas,
                    &circle(0.0, 0.0, 0.7 * r),
                    &solid([255, 255, 255], 60),
                    ts,
                );
                line(canvas, &circle(0.0, 0.0, r), shade(c, 0.6), 0.002, ts);
            }
            ObjectKind::Box => {
                fill(
                    canvas,
                    &rounded_rect(0.0, 0.0, 0.075, 0.075, 0.004),
                    &solid(shade(c, 0.75), 255),
                    ts,
                );
                fill(canvas, &rect(0.0, 0.0, 0.064, 0.064), &tex, ts);
                line(
                    canvas,
                    &rect(0.0, 0.0, 0.064, 0.064),
                    shade(c, 0.55),
                    0.0015,
                    ts,
                );
            }
            ObjectKind::Lid => {
                fill(canvas, &rounded_rect(0.0, 0.0, 0.08, 0.08, 0.006), &tex, ts);
                line(
                    canvas,
                    &rounded_rect(0.0, 0.0, 0.08, 0.08, 0.006),
                    shade(c, 0.6),
                    0.002,
                    ts,
                );
                fill(
                    canvas,
                    &rounded_rect(0.0, 0.0, 0.025, 0.008, 0.004),
                    &solid(shade(c, 0.65), 255),
                    ts,
                );
            }
            ObjectKind::Screwdriver => {
                // Handle on −x, metal shaft to +x.
                fill(
                    canvas,
                    &rect(0.035, 0.0, 0.047, 0.0035),
                    &solid([185, 188, 195], 255),
                    ts,
                );
                fill(
                    canvas,
                    &rect(0.083, 0.0, 0.002, 0.005),
                    &solid([120, 122, 130], 255),
                    ts,
                );
                fill(
                    canvas,
                    &rounded_rect(-0.045, 0.0, 0.037, 0.012, 0.008),
                    &tex,
                    ts,
                );
                for k in [-0.06f32, -0.045, -0.03] {
                    line(
                        canvas,
                        &segment((k, -0.009), (k, 0.009)),
                        shade(c, 0.6),
                        0.002,
                        ts,
                    );
                }
            }
            ObjectKind::Rack => {
                fill(
                    canvas,
                    &rounded_rect(0.0, 0.0, 0.13, 0.065, 0.006),
                    &tex,
                    ts,
                );
                line(
                    canvas,
                    &rounded_rect(0.0, 0.0, 0.13, 0.065, 0.006),
                    shade(c, 0.5),
                    0.002,
                    ts,
                );
                for y in [TOOL_SLOTS[0], SLOT_LOCAL.1, TOOL_SLOTS[1]] {
                    fill(
                        canvas,
                        &rect(0.0, y, 0.115, 0.014),
                        &solid(shade(c, 0.7), 255),
                        ts,
                    );
                }
                // A wrench and a second screwdriver lie parallel in the outer slots.
                let w = TOOL_SLOTS[0];
                fill(
                    canvas,
                    &rect(0.0, w, 0.08, 0.005),
                    &solid([175, 178, 185], 255),
                    ts,
                );
                fill(
                    canvas,
                    &circle(-0.085, w, 0.012),
                    &solid([175, 178, 185], 255),
                    ts,
                );
                fill(
                    canvas,
                    &circle(-0.085, w, 0.005),
                    &solid(shade(c, 0.7), 255),
                    ts,
                );
                fill(
                    canvas,
                    &circle(0.085, w, 0.011),
                    &solid([175, 178, 185], 255),
                    ts,
                );
                let s = TOOL_SLOTS[1];
                fill(
                    canvas,
                    &rect(0.03, s, 0.05, 0.0035),
                    &solid([185, 188, 195], 255),
                    ts,
                );
                fill(
                    canvas,
                    &rounded_rect(-0.05, s, 0.035, 0.011, 0.008),
                    &solid([40, 90, 200], 255),
                    ts,
                );
            }
            ObjectKind::Burger => {
                let r = 0.035;
                fill(
                    canvas,
                    &circle(0.0, 0.0, r + 0.003),
                    &solid([60, 150, 60], 255),
                    ts,
                );
                fill(canvas, &circle(0.0, 0.0, r), &tex, ts);
                line(canvas, &circle(0.0, 0.0, r), shade(c, 0.6), 0.0015, ts);
            }
            ObjectKind::Banana => {
                let body = banana_body();
                fill(canvas, &body, &tex, ts);
                line(canvas, &body, shade(c, 0.65), 0.0015, ts);
                fill(
                    canvas,
                    &circle(-0.057, 0.009, 0.003),
                    &solid([90, 60, 20], 255),
                    ts,
                );
                fill(
                    canvas,
                    &circle(0.057, 0.009, 0.003),
                    &solid([90, 60, 20], 255),
                    ts,
                );
            }
            ObjectKind::BurgerPlate | ObjectKind::BananaPlate => {
                let r = 0.07;
                fill(canvas, &circle(0.0, 0.0, r), &tex, ts);
                fill(
                    canvas,
                    &circle(0.0, 0.0, 0.78 * r),
                    &solid([250, 250, 245], 150),
                    ts,
                );
                line(canvas, &circle(0.0, 0.0, r), shade(c, 0.6), 0.002, ts);
            }
            ObjectKind::ServingZone => {
                fill(
                    canvas,
                    &rect(0.0, 0.0, 0.09, 0.05),
                    &solid([240, 236, 225], 255),
                    ts,
                );
                fill(canvas, &rect(0.0, 0.0, 0.09, 0.05), &tex, ts);
                line(
                    canvas,
                    &rect(0.0, 0.0, 0.09, 0.05),
                    [230, 170, 30],
                    0.006,
                    ts,
                );
                for k in -3..=3 {
                    let x = k as f32 * 0.025;
                    line(
                        canvas,
                        &segment((x - 0.008, -0.05), (x + 0.008, -0.044)),
                        [40, 40, 40],
                        0.002,
                        ts,
                    );
                }
            }
        }
    }

    fn draw_manipulator(&mut self, scene: &Scene, cam: Transform) {
        let hand = scene.hand();
        let p = hand.pose;
        // A hand carrying something up at the lift height is drawn there with it, nearer the
        // lens; its arm reaches to where the wrist is seen.
        let hand_cam = self.camera.transform_at(scene.hand_height());
        let seen = seen_hand_pose(scene);
        match hand.embodiment {
            Embodiment::Robot => self.draw_robot(scene, p, seen, hand.hold, cam, hand_cam),
            Embodiment::Human => {
                // The person works in the robot's cell, the robot parked at home (as a lab
                // records its human videos with the robot's own camera): the robot is part
                // of every scene the networks see, not only of the robot's.
                let home = Manipulator::new(Embodiment::Robot).pose;
                self.draw_robot(scene, home, home, Hold::Free, cam, cam);
                // Forearm from the far edge (the person sits opposite the robot).
                let skin = [226, 178, 140];
                let (elbow, wrist) = human_forearm(seen);
                self.stroke(&segment(elbow, wrist), shade(skin, 0.75), 0.06, cam);
                self.stroke(&segment(elbow, wrist), skin, 0.055, cam);
                let ts = hand_cam.pre_concat(pose_ts(&Pose::new(p.x, p.y, p.theta)));
                let closed = !matches!(hand.hold, Hold::Free);
                let reach = if closed { 0.022 } else { 0.04 };
                for (k, x) in [-0.021f32, -0.007, 0.007, 0.021].iter().enumerate() {
                    let len = reach * [0.85, 1.0, 0.95, 0.8][k];
                    let finger = segment((*x, 0.0), (*x * 1.15, -len));
                    self.stroke(&finger, shade(skin, 0.78), 0.0135, ts);
                    self.stroke(&finger, skin, 0.011, ts);
                }
                let thumb = segment((0.026, 0.015), (0.04, if closed { -0.005 } else { -0.015 }));
                self.stroke(&thumb, shade(skin, 0.78), 0.0145, ts);
                self.stroke(&thumb, skin, 0.012, ts);
                self.fill(
                    &rounded_rect(0.0, 0.018, 0.03, 0.026, 0.014),
                    &solid(shade(skin, 0.78), 255),
                    ts,
                );
                self.fill(
                    &rounded_rect(0.0, 0.018, 0.028, 0.024, 0.013),
                    &solid(skin, 255),
                    ts,
                );
            }
        }
    }

    /// The robot arm and gripper with the wrist at `p`, the gripper as `hold` opens it; the
    /// gripper drawn through `hand_cam` (at its height), the arm through `cam` (the table
    /// plane) to the wrist as seen there, `seen`.
    fn draw_robot(
        &mut self,
        scene: &Scene,
        p: Pose,
        seen: Pose,
        hold: Hold,
        cam: Transform,
        hand_cam: Transform,
    ) {
        // Two-link arm from the base beyond the near edge to where the wrist is seen.
        let [(base, elbow), _] = robot_arm_links(seen);
        let arm = segment(base, elbow);
        let fore = segment(elbow, (seen.x, seen.y));
        for (path, w) in [(&arm, ROBOT_LINK_WIDTHS[0]), (&fore, ROBOT_LINK_WIDTHS[1])] {
            self.stroke(path, [70, 72, 80], w + ROBOT_LINK_OUTLINE, cam);
            self.stroke(path, [150, 154, 165], w, cam);
        }
        self.fill(
            &circle(elbow.0, elbow.1, 0.026),
            &solid([95, 98, 108], 255),
            cam,
        );
        let ts = hand_cam.pre_concat(pose_ts(&p));
        let opening = match hold {
            Hold::Free => GRIPPER_OPEN_OFFSET,
            Hold::Holding { obj, .. } => {
                let (_, hy) = scene.object(obj).spec.shape.half_extents();
                hy.min(GRIPPER_MAX_HOLD_HALF_WIDTH) + GRIPPER_GRASP_CLEARANCE
            }
            _ => GRIPPER_PRESS_OFFSET,
        };
        let lowered = matches!(
            hold,
            Hold::Dragging { .. } | Hold::Pushing | Hold::PressIdle
        );
        if lowered {
            self.fill(&circle(0.0, 0.0, 0.02), &solid([20, 20, 20], 90), ts);
        }
        self.fill(
            &rounded_rect(0.0, 0.0, 0.014, opening + 0.012, 0.004),
            &solid([45, 47, 55], 255),
            ts,
        );
        for s in [-1.0f32, 1.0] {
            self.fill(
                &rounded_rect(
                    0.0,
                    s * opening,
                    GRIPPER_FINGER_HALF[0],
                    GRIPPER_FINGER_HALF[1],
                    0.002,
                ),
                &solid(GRIPPER_FINGER_RGB, 255),
                ts,
            );
        }
        self.fill(&circle(0.0, 0.0, 0.009), &solid([200, 200, 210], 255), ts);
    }

    /// Copy the canvas into an RGB buffer, applying the jitter.
    fn finish(&self, rgb: &mut Vec<u8>) {
        let n = (self.camera.width * self.camera.height) as usize;
        rgb.resize(n * 3, 0);
        let data = self.canvas.data();
        if self.jitter.is_none() {
            for (dst, src) in rgb.chunks_exact_mut(3).zip(data.chunks_exact(4)) {
                dst.copy_from_slice(&src[..3]);
            }
            return;
        }
        let j = self.jitter;
        for (i, (dst, src)) in rgb
            .chunks_exact_mut(3)
            .zip(data.chunks_exact(4))
            .enumerate()
        {
            let l = self.light[i];
            for ch in 0..3 {
                let v = src[ch] as f32 * j.gain[ch] * l;
                dst[ch] = ((v - 128.0) * j.contrast + 128.0 + j.brightness).clamp(0.0, 255.0) as u8;
            }
        }
    }
}

/// `m` indices spread evenly over `0..n`, first and last included (for contact sheets).
pub fn spread_indices(n: usize, m: usize) -> Vec<usize> {
    let m = m.min(n);
    match m {
        0 => Vec::new(),
        1 => vec![0],
        _ => (0..m).map(|k| k * (n - 1) / (m - 1)).collect(),
    }
}

/// Tile `frames` (all the same size) into a grid with `cols` columns and a 2-pixel gutter.
pub fn contact_sheet(frames: &[Frame], cols: usize) -> Option<Frame> {
    let first = frames.first()?;
    let (w, h) = (first.width as usize, first.height as usize);
    let cols = cols.clamp(1, frames.len());
    let rows = frames.len().div_ceil(cols);
    let gap = 2;
    let (sw, sh) = (cols * (w + gap) - gap, rows * (h + gap) - gap);
    let mut rgb = vec![255u8; sw * sh * 3];
    for (k, f) in frames.iter().enumerate() {
        if f.width as usize != w || f.height as usize != h {
            return None;
        }
        let (ox, oy) = ((k % cols) * (w + gap), (k / cols) * (h + gap));
        for row in 0..h {
            let src = &f.rgb[row * w * 3..(row + 1) * w * 3];
            let start = ((oy + row) * sw + ox) * 3;
            rgb[start..start + w * 3].copy_from_slice(src);
        }
    }
    Some(Frame {
        width: sw as u32,
        height: sh as u32,
        rgb,
    })
}

/// The robot arm's two links `(from, to)` in world coordinates (base → elbow → wrist) for a
/// gripper at `wrist`: the planar two-link inverse kinematics the renderer draws.
pub fn robot_arm_links(wrist: Pose) -> [((f32, f32), (f32, f32)); 2] {
    let base = ROBOT_BASE;
    let (l1, l2) = (0.38, 0.38);
    let (dx, dy) = (wrist.x - base.0, wrist.y - base.1);
    let d = (dx * dx + dy * dy).sqrt().clamp(0.05, l1 + l2 - 1e-3);
    let a = dy.atan2(dx)
        - ((l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d))
            .clamp(-1.0, 1.0)
            .acos();
    let elbow = (base.0 + l1 * a.cos(), base.1 + l1 * a.sin());
    [(base, elbow), (elbow, (wrist.x, wrist.y))]
}

/// The human forearm `(elbow, wrist)` in world coordinates for a hand at `hand`.
pub fn human_forearm(hand: Pose) -> ((f32, f32), (f32, f32)) {
    ((hand.x * 0.6, 0.46), (hand.x, hand.y + 0.02))
}

/// The manipulator's links (arm segments, not the gripper or hand itself) as `(from, to)`
/// segments on the table plane, as they are drawn: to where the wrist is seen
/// ([`seen_hand_pose`]).
pub fn manipulator_links(scene: &Scene) -> Vec<((f32, f32), (f32, f32))> {
    let seen = seen_hand_pose(scene);
    match scene.hand().embodiment {
        Embodiment::Robot => robot_arm_links(seen).to_vec(),
        Embodiment::Human => vec![human_forearm(seen)],
    }
}

/// Where the camera sees the hand on the table plane: its pose moved out from the image's
/// centre by the magnification of its height ([`Scene::hand_height`]; the arm is drawn to
/// there).
pub fn seen_hand_pose(scene: &Scene) -> Pose {
    let p = scene.hand().pose;
    // The lens stands over the table's centre whatever the image size.
    let (x, y) = Camera::new(1, 1).seen_on_table(p.x, p.y, scene.hand_height());
    Pose::new(x, y, p.theta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use reset_sim::protocol::{scenarios, ScenarioSet};
    use reset_sim::{Action, Embodiment, Episode, Grip, TaskId};

    /// The static-layer cache must never change a pixel: render a trajectory with one renderer
    /// (cache warm) and every frame with a fresh one (cache cold), and compare.
    #[test]
    fn cached_frames_equal_fresh_frames() {
        let spec = &scenarios(TaskId::Serve, ScenarioSet::Test)[0];
        let mut ep = Episode::build(spec, Embodiment::Robot).unwrap();
        let mut warm = Renderer::new(64, 64);
        let food = ep.scene.find(ObjectKind::Banana).unwrap();
        let p = ep.scene.object(food).pose;
        let actions = [
            Action::new(p.x, p.y, p.theta, Grip::Open),
            Action::new(p.x, p.y, p.theta, Grip::Open),
            Action::new(p.x, p.y, p.theta, Grip::Close),
            Action::new(0.0, -0.1, 0.0, Grip::Close),
            Action::new(0.0, -0.2, 0.0, Grip::Open),
            Action::new(0.1, -0.2, 0.0, Grip::Press),
        ];
        for a in actions.iter().chain(actions.iter()) {
            ep.scene.step(a).unwrap();
            let f1 = warm.render(&ep.scene);
            let f2 = Renderer::new(64, 64).render(&ep.scene);
            assert_eq!(f1, f2);
        }
    }

    /// The block's green, and nothing else in the scene: green well above red and blue.
    fn is_block_green(c: &[u8]) -> bool {
        let (r, g, b) = (c[0] as i32, c[1] as i32, c[2] as i32);
        g > r + 50 && g > b + 25
    }

    #[test]
    fn hidden_objects_are_not_drawn() {
        // The block in the closed box: its green must not appear anywhere.
        let spec = reset_sim::EpisodeSpec {
            task: TaskId::RevealBlock,
            start: reset_sim::Start::Ood("both".into()),
            seed: 5,
        };
        let ep = Episode::build(&spec, Embodiment::Robot).unwrap();
        let f = Renderer::new(224, 224).render(&ep.scene);
        let green = f.rgb.chunks_exact(3).filter(|c| is_block_green(c)).count();
        assert_eq!(green, 0);
        let open = reset_sim::EpisodeSpec {
            start: reset_sim::Start::Id,
            ..spec
        };
        let ep = Episode::build(&open, Embodiment::Robot).unwrap();
        let f = Renderer::new(224, 224).render(&ep.scene);
        let green = f.rgb.chunks_exact(3).filter(|c| is_block_green(c)).count();
        assert!(
            green > 50,
            "visible block should be drawn ({green} green pixels)"
        );
    }

    #[test]
    fn object_lands_where_the_camera_says() {
        // The centre pixel of the cup (blue) is where world_to_pixel puts the cup's centre.
        let spec = reset_sim::EpisodeSpec {
            task: TaskId::RevealBlock,
            start: reset_sim::Start::Id,
            seed: 2,
        };
        let ep = Episode::build(&spec, Embodiment::Robot).unwrap();
        let mut r = Renderer::new(224, 224);
        let f = r.render(&ep.scene);
        let cup = ep
            .scene
            .object(ep.scene.find(ObjectKind::Cup).unwrap())
            .pose;
        let (u, v) = r.camera().world_to_pixel(cup.x, cup.y);
        let px = f.pixel(u as u32, v as u32);
        assert!(px[2] > px[0] + 60, "cup centre pixel {px:?} is not blue");
    }

    #[test]
    fn id_buffer_agrees_with_the_scene() {
        let spec = reset_sim::EpisodeSpec {
            task: TaskId::RevealBlock,
            start: reset_sim::Start::Ood("under_cup".into()),
            seed: 4,
        };
        let ep = Episode::build(&spec, Embodiment::Robot).unwrap();
        let mut r = Renderer::new(224, 224);
        let ids = r.render_ids(&ep.scene);
        let at = |x: f32, y: f32| {
            let (u, v) = r.camera().world_to_pixel(x, y);
            ids[v as usize * 224 + u as usize]
        };
        let cup = ep.scene.find(ObjectKind::Cup).unwrap();
        let block = ep.scene.find(ObjectKind::Block).unwrap();
        let bx = ep.scene.find(ObjectKind::Box).unwrap();
        let c = ep.scene.object(cup).pose;
        assert_eq!(
            at(c.x, c.y),
            PixelOwner::Object(cup),
            "the cup covers the block"
        );
        assert!(
            !ids.contains(&PixelOwner::Object(block)),
            "a hidden block owns no pixel"
        );
        let b = ep.scene.object(bx).pose;
        let (cx, cy) = b.transform_point(0.07, 0.07);
        assert_eq!(at(cx, cy), PixelOwner::Object(bx));
        let h = ep.scene.hand().pose;
        assert_eq!(at(h.x, h.y), PixelOwner::Manipulator);
        assert_eq!(at(-0.29, 0.29), PixelOwner::Table);
        // The colour render is unaffected by id rendering.
        let before = Renderer::new(224, 224).render(&ep.scene);
        assert_eq!(r.render(&ep.scene), before);
    }

    #[test]
    fn jitter_changes_colours_deterministically() {
        let spec = &scenarios(TaskId::CarrotBowl, ScenarioSet::Test)[0];
        let ep = Episode::build(spec, Embodiment::Robot).unwrap();
        let j = Jitter::sample(&mut SimRng::new(3), 1.0);
        let a = Renderer::with_jitter(48, 48, j).render(&ep.scene);
        let b = Renderer::with_jitter(48, 48, j).render(&ep.scene);
        let plain = Renderer::new(48, 48).render(&ep.scene);
        assert_eq!(a, b);
        assert_ne!(a, plain);
    }
}
