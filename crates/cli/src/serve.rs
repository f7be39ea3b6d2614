//! `reset-il policy serve`: any trained method behind a line protocol on stdin/stdout, so that a
//! robot's own control loop (Python, ROS, anything that can run a process) drives it with its
//! camera frames and proprioception and executes what comes back.
//!
//! One JSON object per line in, one per line out, in order; logs go to stderr. Requests:
//!
//! - `{"reset": {"instruction": 0 | "serve burger", "seed": 7}}` starts an episode (both fields
//!   optional: the task's first instruction, seed 0). The seed is what a stochastic policy (the
//!   Diffusion Policy) draws its samples from, so a replayed episode gets the same commands.
//! - `{"act": {"image": "frame.png" | "png_base64": "…" | "rgb_base64": "…", "width": 224,
//!   "height": 224, "state": [x, y, θ, close, press]}}` gives one observation: the top-down
//!   frame (a PNG file, a PNG's bytes in base64, or raw RGB bytes in base64 with its size) and
//!   the robot's state as the datasets' `observation.state`.
//!
//! Replies: `{"reset": {...}}` with the instruction chosen and the task's list;
//! `{"step": n, "command": {...}, "events": [...]}`, the command one of
//! `{"kind": "action", "x", "y", "theta", "grip": "open"|"close"|"press"}` (one 10 Hz pose
//! target), `{"kind": "primitive", "primitive": {"class": "pick_place"|"push_pull"|"rotate",
//! …}}` (a whole primitive for the robot's skill library, table metres and radians),
//! `{"kind": "pick_place_turn", "pick", "place", "turn"}` (a pick-and-place whose wrist turns
//! by `turn` between grasp and release) or `{"kind": "done"}`; the events are the policy's
//! scores, predicted flows and hand-over, as rollouts record them. A bad request gets
//! `{"error": "request N: …"}` and the server goes on; end of input ends it.
//!
//! Why a line protocol: every robot stack can write to a pipe, and the policies stay in one
//! process with their networks loaded (a decision takes milliseconds, loading them seconds).
//! Frames are the simulator's 224×224 view of the table from above unless a camera
//! calibration is given ([`CameraCalibration`]: its frames are rectified onto that view);
//! coordinates are the simulator's table frame (metres, origin at the table's centre) unless
//! the table's pose in the robot's base frame is given ([`Server::with_robot_frame`]: states
//! come in and commands go out in the robot's frame).

use std::io::{BufRead, Write};
use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use base64::Engine;
use reset_policy::TaskName;
use reset_policy::{Command, Observation, Policy};
use reset_render::rectify::TableCorners;
use reset_sim::{Pose, Primitive};
use serde_json::{json, Value};

/// The frame size every policy was trained on (the simulator's camera).
pub const FRAME_SIZE: u32 = 224;

/// A served policy and the episode it is in.
pub struct Server {
    policy: Box<dyn Policy>,
    task: TaskName,
    /// The task's instructions, as `reset`'s index and text name them.
    instructions: Vec<String>,
    /// A real camera's calibration: its frames are rectified onto the simulator's view.
    camera: Option<CameraCalibration>,
    /// The table frame's pose in the robot's base frame, when states and commands are the
    /// robot's: states come in through it, commands go out through it.
    table_in_robot: Option<Pose>,
    /// The current episode's instruction, once `reset` has been asked for.
    instruction: Option<usize>,
    step: u64,
}

impl Server {
    /// Serve `policy` for `task`. The instructions are the simulator's for its tasks; a task of
    /// one's own has those its policy was trained with, and a policy that stores none is refused.
    pub fn new(
        policy: Box<dyn Policy>,
        task: TaskName,
        camera: Option<CameraCalibration>,
    ) -> Result<Self> {
        let instructions = match (task.sim_instructions(), policy.instructions()) {
            (Some(list), _) => list,
            (None, Some(list)) if !list.is_empty() => list,
            (None, _) => bail!(
                "the {} policy stores no instruction list, which a task of one's own (`{}`) \
                 takes its instructions from (retrain it)",
                policy.name(),
                task.name()
            ),
        };
        Ok(Self {
            policy,
            instructions,
            task,
            camera,
            table_in_robot: None,
            instruction: None,
            step: 0,
        })
    }

    /// States in and commands out in the robot's base frame, where the table frame lies at
    /// `table_in_robot` (x, y in m, heading in rad).
    pub fn with_robot_frame(mut self, table_in_robot: Pose) -> Self {
        self.table_in_robot = Some(table_in_robot);
        self
    }

    /// Serve every line of `input`, writing one reply line per request to `output`.
    pub fn run(&mut self, input: impl BufRead, mut output: impl Write) -> Result<()> {
        for (n, line) in input.lines().enumerate() {
            let line = line.context("reading a request from standard input")?;
            if line.trim().is_empty() {
                continue;
            }
            let reply = self
                .handle(&line)
                .unwrap_or_else(|e| json!({ "error": format!("request {}: {e:#}", n + 1) }));
            writeln!(output, "{reply}").context("writing a reply to standard output")?;
            output
                .flush()
                .context("writing a reply to standard output")?;
        }
        Ok(())
    }

    /// The reply to one request line.
    pub fn handle(&mut self, line: &str) -> Result<Value> {
        let request: Value =
            serde_json::from_str(line).map_err(|e| anyhow!("not a JSON object: {e}"))?;
        let Some(map) = request.as_object() else {
            bail!("not a JSON object");
        };
        match (map.get("reset"), map.get("act")) {
            (Some(r), None) => self.reset(r),
            (None, Some(a)) => self.act(a),
            _ => bail!("a request is {{\"reset\": {{...}}}} or {{\"act\": {{...}}}}"),
        }
    }

    fn reset(&mut self, request: &Value) -> Result<Value> {
        let instructions = &self.instructions;
        let instruction = match request.get("instruction") {
            None | Some(Value::Null) => 0,
            Some(Value::Number(n)) => {
                let i = n
                    .as_u64()
                    .ok_or_else(|| anyhow!("instruction {n} is not an index"))?
                    as usize;
                if i >= instructions.len() {
                    bail!(
                        "instruction {i}: {} has {} ({})",
                        self.task.name(),
                        instructions.len(),
                        instructions.join(", ")
                    );
                }
                i
            }
            Some(Value::String(s)) => {
                instructions.iter().position(|t| t == s).ok_or_else(|| {
                    anyhow!(
                        "instruction \"{s}\" is not one of {}'s: {}",
                        self.task.name(),
                        instructions.join(", ")
                    )
                })?
            }
            Some(other) => bail!("instruction {other}: an index or the instruction's text"),
        };
        let seed = match request.get("seed") {
            None | Some(Value::Null) => 0,
            Some(v) => v
                .as_u64()
                .ok_or_else(|| anyhow!("seed {v} is not a non-negative integer"))?,
        };
        self.policy.seed_episode(seed);
        self.policy.reset(self.task.name(), instruction);
        // Events left from a previous episode belong to it.
        self.policy.drain_events();
        self.instruction = Some(instruction);
        self.step = 0;
        Ok(json!({ "reset": {
            "method": self.policy.name(),
            "task": self.task.name(),
            "instruction": instruction,
            "instructions": instructions,
            "seed": seed,
        }}))
    }

    fn act(&mut self, request: &Value) -> Result<Value> {
        let Some(instruction) = self.instruction else {
            bail!("act before reset: start an episode with {{\"reset\": {{}}}} first");
        };
        let (rgb, width, height) = frame(request)?;
        let rgb = match &self.camera {
            Some(camera) => camera.rectify(&rgb, width, height)?,
            None if (width, height) == (FRAME_SIZE, FRAME_SIZE) => rgb,
            None => bail!(
                "the frame is {width}×{height}; the policies see {FRAME_SIZE}×{FRAME_SIZE} \
                 frames of the table from above (give the camera's calibration with \
                 --camera, or crop and resize to it)"
            ),
        };
        let mut state = state(request)?;
        if let Some(frame) = self.table_in_robot {
            let p = frame.relative(&Pose::new(state[0], state[1], state[2]));
            state[..3].copy_from_slice(&[p.x, p.y, p.theta]);
        }
        let obs = Observation {
            rgb,
            width: FRAME_SIZE,
            height: FRAME_SIZE,
            state,
            instruction,
            task: self.task.name().to_string(),
            step: self.step,
        };
        let command = self.policy.act(&obs)?;
        let command = match self.table_in_robot {
            Some(frame) => in_frame(command, &frame),
            None => command,
        };
        let events = self.policy.drain_events();
        let reply = json!({
            "step": self.step,
            "command": command_json(&command),
            "events": events,
        });
        self.step += 1;
        Ok(reply)
    }
}

/// `command` (table frame) in the frame where the table frame lies at `table`: positions
/// carried, headings turned; turns (a rotation's, a pick-and-place's wrist turn) unchanged.
pub fn in_frame(command: Command, table: &Pose) -> Command {
    let point = |p: [f32; 2]| {
        let (x, y) = table.transform_point(p[0], p[1]);
        [x, y]
    };
    let heading = |theta: f32| reset_sim::geometry::wrap_angle(theta + table.theta);
    match command {
        Command::Action(a) => {
            let [x, y] = point([a.x, a.y]);
            Command::Action(reset_sim::Action::new(x, y, heading(a.theta), a.grip))
        }
        Command::Primitive(p) => Command::Primitive(match p {
            Primitive::PickPlace { pick, place, theta } => Primitive::PickPlace {
                pick: point(pick),
                place: point(place),
                theta: heading(theta),
            },
            Primitive::PushPull { start, end } => Primitive::PushPull {
                start: point(start),
                end: point(end),
            },
            Primitive::Rotate { at, delta } => Primitive::Rotate {
                at: point(at),
                delta,
            },
        }),
        Command::PickPlaceTurn { pick, place, turn } => Command::PickPlaceTurn {
            pick: point(pick),
            place: point(place),
            turn,
        },
        Command::Done => Command::Done,
    }
}

/// A command as the protocol writes it.
pub fn command_json(command: &Command) -> Value {
    match command {
        Command::Action(a) => json!({
            "kind": "action", "x": a.x, "y": a.y, "theta": a.theta, "grip": a.grip,
        }),
        Command::Primitive(p) => json!({ "kind": "primitive", "primitive": p }),
        Command::PickPlaceTurn { pick, place, turn } => json!({
            "kind": "pick_place_turn", "pick": pick, "place": place, "turn": turn,
        }),
        Command::Done => json!({ "kind": "done" }),
    }
}

/// The robot's state `[x, y, θ, close, press]` of an `act` request.
fn state(request: &Value) -> Result<[f32; 5]> {
    let values = request
        .get("state")
        .and_then(Value::as_array)
        .ok_or_else(|| anyhow!("no \"state\": [x, y, theta, close, press]"))?;
    if values.len() != 5 {
        bail!(
            "\"state\" has {} values, not 5 ([x, y, theta, close, press])",
            values.len()
        );
    }
    let mut out = [0f32; 5];
    for (i, v) in values.iter().enumerate() {
        let x = v
            .as_f64()
            .ok_or_else(|| anyhow!("\"state\"[{i}] is {v}, not a number"))?;
        if !x.is_finite() || x.abs() > f32::MAX as f64 {
            bail!("\"state\"[{i}] is {x}, not a finite number");
        }
        out[i] = x as f32;
    }
    Ok(out)
}

/// The RGB bytes, width and height of an `act` request's frame.
fn frame(request: &Value) -> Result<(Vec<u8>, u32, u32)> {
    let given: Vec<&str> = ["image", "png_base64", "rgb_base64"]
        .into_iter()
        .filter(|k| request.get(*k).is_some())
        .collect();
    if given.len() != 1 {
        bail!(
            "an act gives its frame once, as \"image\" (a PNG file), \"png_base64\" (a PNG's \
             bytes) or \"rgb_base64\" (raw RGB with \"width\" and \"height\"); this one gives {}",
            if given.is_empty() {
                "none".to_string()
            } else {
                given.join(" and ")
            }
        );
    }
    let base64 = |key: &str| -> Result<Vec<u8>> {
        let data = request[key]
            .as_str()
            .ok_or_else(|| anyhow!("\"{key}\" is not a string"))?;
        base64::engine::general_purpose::STANDARD
            .decode(data)
            .map_err(|e| anyhow!("\"{key}\" is not base64: {e}"))
    };
    match given[0] {
        "image" => {
            let path = &request["image"];
            let path = path
                .as_str()
                .ok_or_else(|| anyhow!("\"image\" is {path}, not a PNG file's path"))?;
            read_png_rgb(Path::new(path))
        }
        "png_base64" => decode_png_rgb(std::io::Cursor::new(base64("png_base64")?))
            .map_err(|e| anyhow!("\"png_base64\": {e}")),
        _ => {
            let bytes = base64("rgb_base64")?;
            let dim = |key: &str| -> Result<u32> {
                request
                    .get(key)
                    .and_then(Value::as_u64)
                    .and_then(|v| u32::try_from(v).ok())
                    .filter(|&v| v > 0)
                    .ok_or_else(|| anyhow!("\"rgb_base64\" needs a positive \"{key}\""))
            };
            let (w, h) = (dim("width")?, dim("height")?);
            let want = w as usize * h as usize * 3;
            if bytes.len() != want {
                bail!(
                    "\"rgb_base64\" holds {} bytes; {w}×{h} RGB is {want}",
                    bytes.len()
                );
            }
            Ok((bytes, w, h))
        }
    }
}

/// An 8-bit PNG file as RGB bytes (grey and alpha converted, alpha dropped), its width and
/// height; each failure names the file.
pub fn read_png_rgb(path: &Path) -> Result<(Vec<u8>, u32, u32)> {
    let file =
        std::fs::File::open(path).map_err(|e| anyhow!("{}: cannot open: {e}", path.display()))?;
    decode_png_rgb(std::io::BufReader::new(file)).map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// A PNG from `source` as RGB bytes (see [`read_png_rgb`]); the error says what is wrong
/// with it, the caller says where it came from.
fn decode_png_rgb(source: impl std::io::BufRead + std::io::Seek) -> Result<(Vec<u8>, u32, u32)> {
    let bad = |what: String| anyhow!("{what}");
    let mut decoder = png::Decoder::new(source);
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder
        .read_info()
        .map_err(|e| bad(format!("not a PNG: {e}")))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| bad("the image is too large".into()))?;
    let mut buf = vec![0; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| bad(format!("truncated or corrupt PNG: {e}")))?;
    let pixels = info.width as usize * info.height as usize;
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => return Err(bad("an indexed PNG was not expanded".into())),
    };
    let data = &buf[..pixels * channels];
    let rgb = match channels {
        1 | 2 => data
            .chunks_exact(channels)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        _ => data
            .chunks_exact(channels)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
    };
    Ok((rgb, info.width, info.height))
}

/// A real camera's view of the table (`policy serve --camera FILE`): its frame size and where
/// the table's corners appear in it, far-left, far-right, near-right, near-left ("far": away
/// from the robot; the simulator's image has the robot at its bottom edge). The corners are
/// those of the simulator's 0.6 m square table, marked on the lab's own.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraCalibration {
    pub image_width: u32,
    pub image_height: u32,
    pub table_corners_px: [[f64; 2]; 4],
}

impl CameraCalibration {
    /// The calibration in `path`, checked: every failure names the file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read the camera calibration", path.display()))?;
        let camera: Self = serde_json::from_str(&text).map_err(|e| {
            anyhow!(
                "{}: not a camera calibration ({{\"image_width\", \"image_height\", \
                 \"table_corners_px\": [[u, v] × 4]}}): {e}",
                path.display()
            )
        })?;
        if camera.image_width == 0 || camera.image_height == 0 {
            bail!("{}: the image size must be positive", path.display());
        }
        // A degenerate quadrilateral fails here, not at the first frame.
        camera
            .corners()
            .view_to_camera(FRAME_SIZE)
            .with_context(|| format!("{}: unusable table corners", path.display()))?;
        Ok(camera)
    }

    fn corners(&self) -> TableCorners {
        TableCorners(self.table_corners_px)
    }

    /// The simulator's `side`² view as this camera would see it (dark beyond the table).
    pub fn project(&self, view: &[u8], side: u32) -> Result<Vec<u8>> {
        Ok(reset_render::rectify::project_view(
            view,
            side,
            &self.corners(),
            self.image_width,
            self.image_height,
            [40, 40, 45],
        )?)
    }

    /// A frame of this camera rectified onto the simulator's [`FRAME_SIZE`]² view.
    pub fn rectify(&self, rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>> {
        if (width, height) != (self.image_width, self.image_height) {
            bail!(
                "the frame is {width}×{height}; the camera calibration is for {}×{}",
                self.image_width,
                self.image_height
            );
        }
        Ok(reset_render::rectify::rectify(
            rgb,
            width,
            height,
            &self.corners(),
            FRAME_SIZE,
        )?)
    }
}

/// What a command does, for comparing two: its kind (and class), the points it goes to (m)
/// and its angle (rad).
fn command_parts(command: &Command) -> (String, Vec<[f32; 2]>, f32) {
    match *command {
        Command::Action(a) => ("action".into(), vec![[a.x, a.y]], a.theta),
        Command::Primitive(p) => {
            let v = p.params();
            let points = match p {
                reset_sim::Primitive::Rotate { at, .. } => vec![at],
                _ => vec![[v[0], v[1]], [v[2], v[3]]],
            };
            (p.class().name().into(), points, v[4])
        }
        Command::PickPlaceTurn { pick, place, turn } => {
            ("pick_place".into(), vec![pick, place], turn)
        }
        Command::Done => ("done".into(), Vec::new(), 0.0),
    }
}

/// `reset-il policy camera-check`: the first decision of `policy` on `starts` seen directly
/// and through `camera` (the simulator's view projected into the camera's frame, then
/// rectified back, as `policy serve --camera` does), compared: how often the two are the
/// same kind of command, how far their points lie apart, how much the score moved.
pub fn camera_check(
    policy: &mut dyn Policy,
    starts: &[reset_sim::EpisodeSpec],
    camera: &CameraCalibration,
) -> Result<Value> {
    use reset_sim::{Embodiment, Episode};
    let mut renderer = reset_render::Renderer::new(FRAME_SIZE, FRAME_SIZE);
    let (mut rows, mut compared) = (Vec::new(), Vec::new());
    let decide = |policy: &mut dyn Policy, spec: &reset_sim::EpisodeSpec, obs: &Observation| {
        policy.seed_episode(spec.seed);
        policy.reset(spec.task.name(), obs.instruction);
        policy.drain_events();
        let command = policy.act(obs)?;
        let score = policy.drain_events().iter().find_map(|e| match e {
            reset_policy::harness::RolloutEvent::Score { score, .. } => Some(*score),
            _ => None,
        });
        anyhow::Ok((command, score))
    };
    for spec in starts {
        let ep = Episode::build(spec, Embodiment::Robot)?;
        let direct = reset_policy::harness::observe(&mut renderer, &ep, FRAME_SIZE);
        let seen = camera.project(&direct.rgb, FRAME_SIZE)?;
        let through = Observation {
            rgb: camera.rectify(&seen, camera.image_width, camera.image_height)?,
            ..direct.clone()
        };
        let (a, score_a) = decide(policy, spec, &direct)?;
        let (b, score_b) = decide(policy, spec, &through)?;
        let ((kind_a, points_a, angle_a), (kind_b, points_b, angle_b)) =
            (command_parts(&a), command_parts(&b));
        let apart_cm = points_a
            .iter()
            .zip(&points_b)
            .map(|(p, q)| 100.0 * (p[0] - q[0]).hypot(p[1] - q[1]))
            .fold(0.0f32, f32::max);
        // What a two-point command does to the object: its displacement. A drag may press on
        // another point of the same rim and move the object just as far.
        let motion =
            |p: &[[f32; 2]]| (p.len() == 2).then(|| [p[1][0] - p[0][0], p[1][1] - p[0][1]]);
        let motion_apart_cm = match (motion(&points_a), motion(&points_b)) {
            (Some(a), Some(b)) if kind_a == kind_b => {
                Some(100.0 * (a[0] - b[0]).hypot(a[1] - b[1]))
            }
            _ => None,
        };
        let same_kind = kind_a == kind_b;
        let score_moved = score_a.zip(score_b).map(|(a, b)| f64::from((a - b).abs()));
        rows.push(json!({
            "seed": spec.seed,
            "start": spec.start.label(),
            "direct": command_json(&a),
            "through_camera": command_json(&b),
            "same_kind": same_kind,
            "apart_cm": same_kind.then_some(apart_cm),
            "motion_apart_cm": motion_apart_cm,
            "angle_apart_deg": same_kind.then(|| (angle_a - angle_b).abs().to_degrees()),
            "score": [score_a, score_b],
        }));
        compared.push(Compared {
            same_kind,
            apart_cm: f64::from(apart_cm),
            motion_apart_cm: motion_apart_cm.map(f64::from),
            angle_apart_deg: f64::from((angle_a - angle_b).abs().to_degrees()),
            score_moved,
        });
    }
    let same: Vec<&Compared> = compared.iter().filter(|c| c.same_kind).collect();
    let of_same =
        |f: fn(&Compared) -> f64| crate::train::median(same.iter().map(|c| f(c)).collect());
    Ok(json!({
        "starts": rows.len(),
        "same_kind": same.len(),
        "median_apart_cm": of_same(|c| c.apart_cm),
        "max_apart_cm": same.iter().map(|c| c.apart_cm).reduce(f64::max),
        "median_motion_apart_cm":
            crate::train::median(same.iter().filter_map(|c| c.motion_apart_cm).collect()),
        "median_angle_apart_deg": of_same(|c| c.angle_apart_deg),
        "median_score_moved":
            crate::train::median(compared.iter().filter_map(|c| c.score_moved).collect()),
        "decisions": rows,
    }))
}

/// One start's two decisions compared (see [`camera_check`]).
struct Compared {
    same_kind: bool,
    /// The farthest pair of corresponding points (cm).
    apart_cm: f64,
    /// How far the two displacements of a two-point command differ (cm).
    motion_apart_cm: Option<f64>,
    angle_apart_deg: f64,
    score_moved: Option<f64>,
}

/// Serve `policy` for `task` on this process's standard input and output.
pub fn serve_stdio(
    policy: Box<dyn Policy>,
    task: TaskName,
    what: &Path,
    camera: Option<CameraCalibration>,
    table_in_robot: Option<Pose>,
) -> Result<()> {
    eprintln!(
        "serving {} for {} from {} on stdin/stdout (one JSON request per line; see \
         `reset-il policy serve --help`){}",
        policy.name(),
        task.name(),
        what.display(),
        if camera.is_some() {
            "; frames rectified through the camera calibration"
        } else {
            ""
        }
    );
    let stdin = std::io::stdin();
    let stdout = std::io::stdout();
    let mut server = Server::new(policy, task, camera)?;
    if let Some(frame) = table_in_robot {
        server = server.with_robot_frame(frame);
    }
    server.run(stdin.lock(), stdout.lock())
}

#[cfg(test)]
mod tests {
    use super::*;
    use reset_sim::{Action, Grip};

    /// What the test policy saw of each observation: instruction, step, state, first byte.
    type Seen = std::rc::Rc<std::cell::RefCell<Vec<(usize, u64, [f32; 5], u8)>>>;

    /// A policy that answers each act with an action at the state it was given, and records
    /// what it saw.
    struct Echo {
        seen: Seen,
    }

    impl Policy for Echo {
        fn name(&self) -> &str {
            "echo"
        }
        fn reset(&mut self, _: &str, _: usize) {}
        fn act(&mut self, obs: &Observation) -> reset_policy::Result<Command> {
            self.seen
                .borrow_mut()
                .push((obs.instruction, obs.step, obs.state, obs.rgb[0]));
            let s = obs.state;
            Ok(Command::Action(Action::new(s[0], s[1], s[2], Grip::Close)))
        }
    }

    fn server() -> (Server, Seen) {
        let seen = Seen::default();
        let policy = Echo { seen: seen.clone() };
        (
            Server::new(Box::new(policy), reset_sim::TaskId::Serve.into(), None).unwrap(),
            seen,
        )
    }

    /// Every reply of `server` to the request lines of `input`.
    fn serve_all(server: &mut Server, input: &str) -> Vec<Value> {
        let mut out = Vec::new();
        server.run(input.as_bytes(), &mut out).unwrap();
        String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    fn rgb_request(first: u8, state: &str) -> String {
        let mut rgb = vec![9u8; (FRAME_SIZE * FRAME_SIZE * 3) as usize];
        rgb[0] = first;
        let data = base64::engine::general_purpose::STANDARD.encode(&rgb);
        format!(
            r#"{{"act": {{"rgb_base64": "{data}", "width": 224, "height": 224, "state": {state}}}}}"#
        )
    }

    #[test]
    fn an_episode_passes_frames_state_instruction_and_steps_to_the_policy() {
        let (mut server, seen) = server();
        let input = format!(
            "{}\n\n{}\n{}\n",
            r#"{"reset": {"instruction": "serve banana", "seed": 3}}"#,
            rgb_request(17, "[0.1, -0.2, 0.5, 1, 0]"),
            rgb_request(18, "[0.3, 0.0, 0.0, 0, 0]"),
        );
        let replies = serve_all(&mut server, &input);
        assert_eq!(replies.len(), 3, "{replies:?}");
        assert_eq!(replies[0]["reset"]["instruction"], 1);
        assert_eq!(replies[0]["reset"]["task"], "serve");
        assert_eq!(replies[1]["step"], 0);
        assert_eq!(replies[2]["step"], 1);
        let c = &replies[1]["command"];
        assert_eq!(c["kind"], "action");
        assert_eq!(c["grip"], "close");
        assert!((c["x"].as_f64().unwrap() - 0.1).abs() < 1e-6, "{c}");
        assert!((c["theta"].as_f64().unwrap() - 0.5).abs() < 1e-6, "{c}");
        let seen = seen.borrow();
        assert_eq!(seen.len(), 2);
        assert_eq!(seen[0], (1, 0, [0.1, -0.2, 0.5, 1.0, 0.0], 17));
        assert_eq!(seen[1].1, 1);
        assert_eq!(seen[1].3, 18);
    }

    #[test]
    fn bad_requests_get_one_error_each_and_the_server_goes_on() {
        let (mut server, seen) = server();
        let missing = std::env::temp_dir().join("reset-serve-no-such-frame.png");
        let lines = [
            rgb_request(1, "[0, 0, 0, 0, 0]"), // before reset
            r#"{"reset": {"instruction": 5}}"#.to_string(),
            r#"{"reset": {"instruction": "serve soup"}}"#.to_string(),
            "not json".to_string(),
            r#"{"reset": {}}"#.to_string(),
            rgb_request(1, "[0, 0, 0, 0]"),
            rgb_request(1, "[0, 0, \"x\", 0, 0]"),
            format!(
                r#"{{"act": {{"image": "{}", "state": [0,0,0,0,0]}}}}"#,
                missing.display()
            ),
            r#"{"act": {"rgb_base64": "AAAA", "width": 224, "height": 224, "state": [0,0,0,0,0]}}"#
                .to_string(),
            r#"{"act": {"rgb_base64": "AAAA", "width": 1, "height": 1, "state": [0,0,0,0,0]}}"#
                .to_string(),
            rgb_request(1, "[0, 0, 0, 0, 0]"),
            // A PNG's bytes cut short, and two frames at once.
            r#"{"act": {"png_base64": "iVBORw0KGgo=", "state": [0,0,0,0,0]}}"#.to_string(),
            r#"{"act": {"image": "a.png", "png_base64": "", "state": [0,0,0,0,0]}}"#.to_string(),
        ];
        let replies = serve_all(&mut server, &lines.join("\n"));
        assert_eq!(replies.len(), lines.len());
        let error = |i: usize| replies[i]["error"].as_str().unwrap_or("").to_string();
        let missing = missing.display().to_string();
        for (i, want) in [
            (0, "request 1: act before reset"),
            (1, "instruction 5"),
            (2, "serve burger, serve banana"),
            (3, "request 4: not a JSON object"),
            (5, "4 values, not 5"),
            (6, "\"state\"[2]"),
            (7, missing.as_str()),
            (8, "holds 3 bytes"),
            (9, "1×1; the policies see 224×224"),
            (11, "\"png_base64\": not a PNG"),
            (12, "image and png_base64"),
        ] {
            assert!(error(i).contains(want), "request {}: {}", i + 1, error(i));
        }
        assert_eq!(replies[4]["reset"]["instruction"], 0);
        // The eleventh one is good: the policy saw only it.
        assert_eq!(replies[10]["step"], 0, "{:?}", replies[10]);
        assert_eq!(seen.borrow().len(), 1);
    }

    #[test]
    fn a_calibrated_cameras_frames_are_rectified_before_the_policy_sees_them() {
        let dir = std::env::temp_dir().join(format!("reset-serve-camera-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A camera that sees the table at twice the view's size: each view pixel is a 2×2
        // block, and the view pixel's centre falls between the block's centres, so the
        // rectified frame is the view exactly.
        let path = dir.join("camera.json");
        std::fs::write(
            &path,
            r#"{"image_width": 448, "image_height": 448,
                "table_corners_px": [[0, 0], [448, 0], [448, 448], [0, 448]]}"#,
        )
        .unwrap();
        let camera = CameraCalibration::load(&path).unwrap();
        let view: Vec<u8> = (0..FRAME_SIZE * FRAME_SIZE * 3)
            .map(|i| (i % 251) as u8)
            .collect();
        let side = 2 * FRAME_SIZE as usize;
        let mut frame = vec![0u8; side * side * 3];
        for y in 0..side {
            for x in 0..side {
                let from = ((y / 2) * FRAME_SIZE as usize + x / 2) * 3;
                frame[(y * side + x) * 3..(y * side + x) * 3 + 3]
                    .copy_from_slice(&view[from..from + 3]);
            }
        }
        assert_eq!(camera.rectify(&frame, 448, 448).unwrap(), view);
        let (mut server, seen) = server();
        server.camera = Some(camera);
        let data = base64::engine::general_purpose::STANDARD.encode(&frame);
        let act = format!(
            r#"{{"act": {{"rgb_base64": "{data}", "width": 448, "height": 448, "state": [0,0,0,0,0]}}}}"#
        );
        let small = rgb_request(1, "[0, 0, 0, 0, 0]");
        let input = format!("{{\"reset\": {{}}}}\n{act}\n{small}\n");
        let replies = serve_all(&mut server, &input);
        assert_eq!(replies[1]["step"], 0, "{:?}", replies[1]);
        assert_eq!(seen.borrow()[0].3, view[0]);
        let error = replies[2]["error"].as_str().unwrap();
        assert!(
            error.contains("the camera calibration is for 448×448"),
            "{error}"
        );
        // Bad calibrations: each error names the file.
        for (name, text, why) in [
            ("missing.json", None, "cannot read"),
            (
                "short.json",
                Some(r#"{"image_width": 4, "image_height": 4, "table_corners_px": [[0, 0]]}"#),
                "not a camera calibration",
            ),
            (
                "line.json",
                Some(
                    r#"{"image_width": 4, "image_height": 4, "table_corners_px": [[0, 0], [1, 1], [2, 2], [0, 3]]}"#,
                ),
                "unusable table corners",
            ),
        ] {
            let bad = dir.join(name);
            if let Some(text) = text {
                std::fs::write(&bad, text).unwrap();
            }
            let err = format!("{:#}", CameraCalibration::load(&bad).unwrap_err());
            assert!(
                err.contains(&bad.display().to_string()) && err.contains(why),
                "{err}"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn states_and_commands_go_through_the_robots_frame() {
        // The table frame at (0.5, 0.1) in the robot's, turned by 90°: table (0.1, 0) is
        // robot (0.5, 0.2) by hand (R(90°)·(0.1, 0) = (0, 0.1)), and a heading gains 90°.
        let table = Pose::new(0.5, 0.1, std::f32::consts::FRAC_PI_2);
        let rotate = Command::Primitive(Primitive::Rotate {
            at: [0.1, 0.0],
            delta: 0.3,
        });
        let Command::Primitive(Primitive::Rotate { at, delta }) = in_frame(rotate, &table) else {
            panic!("kind changed");
        };
        assert!(
            (at[0] - 0.5).abs() < 1e-6 && (at[1] - 0.2).abs() < 1e-6,
            "{at:?}"
        );
        assert_eq!(delta, 0.3);
        let place = Command::Primitive(Primitive::PickPlace {
            pick: [0.0, 0.0],
            place: [0.0, -0.1],
            theta: 0.2,
        });
        let Command::Primitive(Primitive::PickPlace { pick, place, theta }) =
            in_frame(place, &table)
        else {
            panic!("kind changed");
        };
        assert!((pick[0] - 0.5).abs() < 1e-6 && (pick[1] - 0.1).abs() < 1e-6);
        assert!(
            (place[0] - 0.6).abs() < 1e-6 && (place[1] - 0.1).abs() < 1e-6,
            "{place:?}"
        );
        assert!((theta - (0.2 + std::f32::consts::FRAC_PI_2)).abs() < 1e-6);
        // Served: the policy sees the robot's state in the table frame, and its action at
        // that state comes back as the state it was given.
        let (server, seen) = server();
        let mut server = server.with_robot_frame(table);
        let replies = serve_all(
            &mut server,
            &format!(
                "{{\"reset\": {{}}}}\n{}\n",
                rgb_request(1, "[0.5, 0.2, 1.0, 0, 0]")
            ),
        );
        let s = seen.borrow()[0].2;
        assert!((s[0] - 0.1).abs() < 1e-6 && s[1].abs() < 1e-6, "{s:?}");
        assert!(
            (s[2] - (1.0 - std::f32::consts::FRAC_PI_2)).abs() < 1e-6,
            "{s:?}"
        );
        let c = &replies[1]["command"];
        for (key, want) in [("x", 0.5), ("y", 0.2), ("theta", 1.0)] {
            assert!((c[key].as_f64().unwrap() - want).abs() < 1e-5, "{c}");
        }
    }

    #[test]
    fn commands_of_every_kind_are_written_with_their_parameters() {
        let rotate = Primitive::Rotate {
            at: [0.1, 0.2],
            delta: 0.5,
        };
        let c = command_json(&Command::Primitive(rotate));
        assert_eq!(c["kind"], "primitive");
        assert_eq!(c["primitive"]["class"], "rotate");
        assert!((c["primitive"]["delta"].as_f64().unwrap() - 0.5).abs() < 1e-6);
        let c = command_json(&Command::PickPlaceTurn {
            pick: [0.0, 0.1],
            place: [0.2, 0.3],
            turn: -0.25,
        });
        assert_eq!(c["kind"], "pick_place_turn");
        assert_eq!(c["place"].as_array().map(Vec::len), Some(2));
        assert_eq!(command_json(&Command::Done)["kind"], "done");
        let a = command_json(&Command::Action(Action::new(0.0, 0.0, 0.0, Grip::Press)));
        assert_eq!(a["grip"], "press");
    }

    #[test]
    fn a_png_frame_reads_as_its_rgb_bytes_and_a_broken_one_names_its_file() {
        let dir = std::env::temp_dir().join(format!("reset-serve-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A 2×1 RGBA PNG: the alpha is dropped.
        let path = dir.join("f.png");
        {
            let file = std::fs::File::create(&path).unwrap();
            let mut enc = png::Encoder::new(std::io::BufWriter::new(file), 2, 1);
            enc.set_color(png::ColorType::Rgba);
            enc.set_depth(png::BitDepth::Eight);
            let mut w = enc.write_header().unwrap();
            w.write_image_data(&[1, 2, 3, 255, 4, 5, 6, 0]).unwrap();
        }
        let (rgb, w, h) = read_png_rgb(&path).unwrap();
        assert_eq!((w, h), (2, 1));
        assert_eq!(rgb, vec![1, 2, 3, 4, 5, 6]);
        // The same bytes inline.
        let inline =
            base64::engine::general_purpose::STANDARD.encode(std::fs::read(&path).unwrap());
        let request = json!({ "png_base64": inline });
        assert_eq!(frame(&request).unwrap(), (vec![1, 2, 3, 4, 5, 6], 2, 1));
        // Cut short: an error naming the file.
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.join("cut.png");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let err = read_png_rgb(&cut).unwrap_err().to_string();
        assert!(err.contains(&cut.display().to_string()), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
