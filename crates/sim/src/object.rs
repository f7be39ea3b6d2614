//! The object catalogue: every kind of object the four tasks use, with its footprint, colour,
//! height, drawing layer and the affordances that the grasp, press and placement rules read.

use crate::geometry::Shape;
use serde::{Deserialize, Serialize};
use std::fmt;

/// Index of an object in a [`crate::Scene`].
pub type ObjectId = usize;

/// Every kind of object in the benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    Carrot,
    Bowl,
    Block,
    Cup,
    Box,
    Lid,
    Screwdriver,
    Rack,
    Burger,
    Banana,
    BurgerPlate,
    BananaPlate,
    ServingZone,
}

impl ObjectKind {
    pub const ALL: [ObjectKind; 13] = [
        ObjectKind::Carrot,
        ObjectKind::Bowl,
        ObjectKind::Block,
        ObjectKind::Cup,
        ObjectKind::Box,
        ObjectKind::Lid,
        ObjectKind::Screwdriver,
        ObjectKind::Rack,
        ObjectKind::Burger,
        ObjectKind::Banana,
        ObjectKind::BurgerPlate,
        ObjectKind::BananaPlate,
        ObjectKind::ServingZone,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ObjectKind::Carrot => "carrot",
            ObjectKind::Bowl => "bowl",
            ObjectKind::Block => "block",
            ObjectKind::Cup => "cup",
            ObjectKind::Box => "box",
            ObjectKind::Lid => "lid",
            ObjectKind::Screwdriver => "screwdriver",
            ObjectKind::Rack => "rack",
            ObjectKind::Burger => "burger",
            ObjectKind::Banana => "banana",
            ObjectKind::BurgerPlate => "burger_plate",
            ObjectKind::BananaPlate => "banana_plate",
            ObjectKind::ServingZone => "serving_zone",
        }
    }

    /// The static description of this kind.
    pub fn spec(self) -> ObjectSpec {
        use ObjectKind::*;
        let base = ObjectSpec {
            shape: Shape::Disc { r: 0.02 },
            color: [200, 200, 200],
            height: 0.03,
            layer: 3,
            graspable: false,
            pressable: true,
            fixed: false,
            physical: true,
            container: false,
            cover: false,
            lid: false,
            symmetry: 0,
            density: 400.0,
        };
        match self {
            Carrot => ObjectSpec {
                shape: Shape::Capsule {
                    half_len: 0.045,
                    r: 0.014,
                },
                color: [237, 125, 35],
                height: 0.03,
                graspable: true,
                symmetry: 2,
                ..base
            },
            Bowl => ObjectSpec {
                shape: Shape::Disc { r: 0.09 },
                color: [236, 238, 242],
                height: 0.06,
                layer: 2,
                container: true,
                density: 500.0,
                ..base
            },
            Block => ObjectSpec {
                shape: Shape::Rect { hx: 0.02, hy: 0.02 },
                color: [40, 170, 80],
                height: 0.04,
                graspable: true,
                symmetry: 4,
                ..base
            },
            Cup => ObjectSpec {
                shape: Shape::Disc { r: 0.038 },
                color: [60, 110, 210],
                height: 0.09,
                layer: 4,
                graspable: true,
                cover: true,
                ..base
            },
            Box => ObjectSpec {
                shape: Shape::Rect {
                    hx: 0.075,
                    hy: 0.075,
                },
                color: [150, 105, 60],
                height: 0.1,
                layer: 2,
                container: true,
                symmetry: 4,
                density: 800.0,
                ..base
            },
            Lid => ObjectSpec {
                shape: Shape::Rect { hx: 0.08, hy: 0.08 },
                color: [196, 150, 95],
                height: 0.015,
                layer: 5,
                graspable: true,
                lid: true,
                symmetry: 4,
                ..base
            },
            Screwdriver => ObjectSpec {
                shape: Shape::Capsule {
                    half_len: 0.07,
                    r: 0.012,
                },
                color: [220, 40, 40],
                height: 0.025,
                graspable: true,
                symmetry: 2,
                ..base
            },
            Rack => ObjectSpec {
                shape: Shape::Rect {
                    hx: 0.13,
                    hy: 0.065,
                },
                color: [95, 95, 105],
                height: 0.02,
                layer: 1,
                pressable: false,
                fixed: true,
                container: true,
                symmetry: 2,
                ..base
            },
            Burger => ObjectSpec {
                shape: Shape::Disc { r: 0.035 },
                color: [170, 105, 45],
                height: 0.06,
                graspable: true,
                ..base
            },
            Banana => ObjectSpec {
                shape: Shape::Capsule {
                    half_len: 0.045,
                    r: 0.016,
                },
                color: [245, 210, 50],
                height: 0.035,
                graspable: true,
                symmetry: 2,
                ..base
            },
            BurgerPlate => ObjectSpec {
                shape: Shape::Disc { r: 0.07 },
                color: [225, 80, 80],
                height: 0.015,
                layer: 1,
                container: true,
                density: 300.0,
                ..base
            },
            BananaPlate => ObjectSpec {
                shape: Shape::Disc { r: 0.07 },
                color: [70, 150, 220],
                height: 0.015,
                layer: 1,
                container: true,
                density: 300.0,
                ..base
            },
            ServingZone => ObjectSpec {
                shape: Shape::Rect { hx: 0.09, hy: 0.05 },
                color: [250, 250, 250],
                height: 0.0,
                layer: 0,
                pressable: false,
                fixed: true,
                physical: false,
                symmetry: 2,
                ..base
            },
        }
    }
}

impl fmt::Display for ObjectKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What a kind of object is and what can be done with it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObjectSpec {
    /// Footprint from above, in the object frame.
    pub shape: Shape,
    /// Base colour (sRGB).
    pub color: [u8; 3],
    /// Height above the table in metres (for drawing shadows and stacking order).
    pub height: f32,
    /// Drawing layer among objects standing on the same support (0 = flat on the table).
    pub layer: u8,
    /// Can be picked up with a top-down grasp.
    pub graspable: bool,
    /// Can be pressed on and dragged or twisted by a lowered gripper.
    pub pressable: bool,
    /// Never moves (rack, serving zone).
    pub fixed: bool,
    /// Has a collider (the serving zone is only a marking on the table).
    pub physical: bool,
    /// Objects released above it land inside/on it and move with it.
    pub container: bool,
    /// Released over a small object, it covers (hides) that object.
    pub cover: bool,
    /// Released over a container, it closes it and hides what is inside.
    pub lid: bool,
    /// Rotational symmetry of the footprint (0 round, 2 rod, 4 square) for grasp alignment.
    pub symmetry: u32,
    /// Areal density in kg/m² (only ratios matter for pushing).
    pub density: f32,
}
