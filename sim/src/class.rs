//! The ten terrain classes of the paper (Table I), their colours and the RELLIS-3D mapping.

use serde::{Deserialize, Serialize};

/// A semantic class, as in Table I of the paper. The discriminant is the class index used in
/// every label array, confusion matrix and network output of the project.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Class {
    Void = 0,
    Dynamic = 1,
    Static = 2,
    Road = 3,
    Grass = 4,
    Dirt = 5,
    Puddle = 6,
    Rubble = 7,
    Tree = 8,
    Bush = 9,
}

/// Label value for a BEV cell with no information (no point, outside the world): excluded
/// from every score.
pub const UNKNOWN_LABEL: u8 = 255;

/// Label value an image segmentation gives the sky, where it tells the sky from the other
/// void (RELLIS-3D's ontology does: its `sky` is merged into `void` only for the ten classes):
/// no surface, so a LiDAR return that projects onto it was not measured there (an edge, the
/// camera's blur, the segmentation's own bleeding). Scored as `void` ([`sky_as_void`]); the
/// pseudo-labels can drop such returns' votes.
pub const SKY_LABEL: u8 = Class::COUNT as u8;

/// A segmentation's label in the ten classes: [`SKY_LABEL`] becomes `void`, the rest stay.
pub fn sky_as_void(label: u8) -> u8 {
    if label == SKY_LABEL { Class::Void.index() } else { label }
}

impl Class {
    /// Number of classes, K in the paper.
    pub const COUNT: usize = 10;

    /// Every class in index order.
    pub const ALL: [Class; Class::COUNT] = [
        Class::Void,
        Class::Dynamic,
        Class::Static,
        Class::Road,
        Class::Grass,
        Class::Dirt,
        Class::Puddle,
        Class::Rubble,
        Class::Tree,
        Class::Bush,
    ];

    /// The class with index `index`, or `None` past the last one.
    pub fn from_index(index: u8) -> Option<Class> {
        Class::ALL.get(index as usize).copied()
    }

    /// The class index (0..10).
    pub fn index(self) -> u8 {
        self as u8
    }

    /// The name used in tables and reports (lower case, as in Table I).
    pub fn name(self) -> &'static str {
        match self {
            Class::Void => "void",
            Class::Dynamic => "dynamic",
            Class::Static => "static",
            Class::Road => "road",
            Class::Grass => "grass",
            Class::Dirt => "dirt",
            Class::Puddle => "puddle",
            Class::Rubble => "rubble",
            Class::Tree => "tree",
            Class::Bush => "bush",
        }
    }

    /// The colour of the class in the paper's palette (its `\definecolor` lines), as RGB8.
    pub fn color_rgb8(self) -> [u8; 3] {
        // The paper gives these as floats; rounded to the nearest 8-bit value.
        match self {
            Class::Void => [0, 0, 0],
            Class::Dynamic => [0, 0, 255],
            Class::Static => [255, 0, 0],
            Class::Road => [255, 200, 0],
            Class::Grass => [0, 255, 0],
            Class::Dirt => [160, 70, 20],
            Class::Puddle => [0, 200, 255],
            Class::Rubble => [100, 100, 100],
            Class::Tree => [200, 240, 200],
            Class::Bush => [0, 86, 0],
        }
    }

    /// The class a RELLIS-3D ontology id maps to (`../shared/DESIGN.md`), or `None` for ids
    /// the paper does not use.
    pub fn from_rellis_id(id: u32) -> Option<Class> {
        Some(match id {
            0 | 7 => Class::Void,
            8 | 17 => Class::Dynamic,
            5 | 9 | 12 | 15 | 18 | 27 => Class::Static,
            10 | 23 => Class::Road,
            3 => Class::Grass,
            1 | 33 => Class::Dirt,
            31 | 6 => Class::Puddle,
            34 => Class::Rubble,
            4 => Class::Tree,
            19 => Class::Bush,
            _ => return None,
        })
    }

    /// The RELLIS-3D id written for this class when nothing more specific is known (a moving
    /// person or vehicle, a pole or a building, carry their own id through [`crate::ObjectKind`]).
    pub fn default_rellis_id(self) -> u32 {
        match self {
            Class::Void => 0,
            Class::Dynamic => 17,
            Class::Static => 9,
            Class::Road => 10,
            Class::Grass => 3,
            Class::Dirt => 1,
            Class::Puddle => 31,
            Class::Rubble => 34,
            Class::Tree => 4,
            Class::Bush => 19,
        }
    }
}

impl std::fmt::Display for Class {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_round_trip() {
        for class in Class::ALL {
            assert_eq!(Class::from_index(class.index()), Some(class));
        }
        assert_eq!(Class::from_index(10), None);
    }

    #[test]
    fn rellis_mapping_matches_design() {
        assert_eq!(Class::from_rellis_id(33), Some(Class::Dirt)); // mud
        assert_eq!(Class::from_rellis_id(7), Some(Class::Void)); // sky
        assert_eq!(Class::from_rellis_id(27), Some(Class::Static)); // barrier
        assert_eq!(Class::from_rellis_id(2), None);
        for class in Class::ALL {
            assert_eq!(Class::from_rellis_id(class.default_rellis_id()), Some(class));
        }
    }

    /// The sky is `void` where there is no surface: void at depth 0 (and below) becomes the
    /// sky, void on a surface stays void, the other classes stay what they are whatever the
    /// depth; without a depth image nothing changes. The ten classes take the sky back as void.
    #[test]
    fn the_sky_is_the_void_without_a_surface() {
        use crate::sensor::camera::render::CameraFrame;
        let (void, grass) = (Class::Void.index(), Class::Grass.index());
        let mut frame = CameraFrame {
            width: 5,
            height: 1,
            rgb: vec![0; 15],
            label: vec![void, void, grass, void, UNKNOWN_LABEL],
            depth_m: vec![0.0, 4.0, 0.0, -1.0, 0.0],
        };
        assert_eq!(
            frame.label_with_sky(),
            [SKY_LABEL, void, grass, SKY_LABEL, UNKNOWN_LABEL]
        );
        assert_eq!(
            frame.label_with_sky().into_iter().map(sky_as_void).collect::<Vec<_>>(),
            frame.label
        );
        frame.depth_m.clear();
        assert_eq!(frame.label_with_sky(), frame.label);
        assert_eq!(Class::from_index(SKY_LABEL), None, "the sky is none of the ten");
    }
}
