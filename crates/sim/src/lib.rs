//! # reset-sim
//!
//! A planar tabletop simulator for the ReSET benchmark ("Prepare Before You Act", Dai, Keyser
//! and Losey): rapier2d physics seen from above, the objects of the paper's four tasks, a robot
//! gripper and a human hand, action primitives and their scripted controller, and the tasks
//! themselves (start samplers, success predicates, test protocol).
//!
//! Units are SI everywhere: metres, radians, seconds. Knows nothing of rendering or learning.

pub mod error;
pub mod geometry;
pub mod object;
pub mod physics;
pub mod play;
pub mod primitive;
pub mod protocol;
pub mod rng;
pub mod scene;
pub mod soak;
pub mod task;

pub use error::{Result, SimError};
pub use geometry::{Pose, Rect, Shape};
pub use object::{ObjectId, ObjectKind, ObjectSpec};
pub use primitive::{
    execute, MotionStyle, Primitive, PrimitiveClass, PrimitiveExecutor, PrimitiveOutcome,
};
pub use protocol::ScenarioSet;
pub use rng::SimRng;
pub use scene::{
    Action, Embodiment, Grip, Hold, Manipulator, Object, Relation, Scene, SceneSnapshot,
};
pub use task::{Episode, EpisodeSpec, Start, Task, TaskId};
