//! The materials' looks: colours, texture scales and relief, one entry per material id, read by
//! the shader from a uniform array.
//!
//! Every material is the same few operations with its own numbers (three value noises at its
//! own scales, a palette of three colours, grain, and optionally stones, tyre tracks and mud):
//! Mesa's llvmpipe shades the lanes of a fragment block with masks, so a shader pays for every
//! branch any material takes; one parameterised path costs one material's work.
//!
//! Colours overlap across classes on purpose, so that a colour lookup cannot tell them apart
//! and a segmenter must read texture and shape: dirt, rubble, leaf litter, dusty road and dry
//! grass draw from one soil palette (rubble differs by its stones and cracks, dirt by its fine
//! grain, tyre tracks and mud, grass by its tufts), tree crowns and bushes share one foliage
//! palette (they differ in clump size and shape).

use crate::sensor::camera::mesh::material;

/// How a material's texture coordinates are taken from the world position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Coords {
    /// The ground plane (x, y).
    Ground,
    /// Foliage: a slanted plane, so that crowns are textured on their sides too.
    Foliage,
    /// Bark: vertical streaks.
    Bark,
}

/// One material's look.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MaterialLook {
    /// Two colours blended by the first noise (or by each stone's own draw), and a third blended
    /// in where the second noise passes `c_edges` (by up to `c_weight`).
    pub a: [f32; 3],
    pub b: [f32; 3],
    pub c: [f32; 3],
    /// Scales of the three noises, cycles per metre: palette, patches, grain.
    pub freq: [f32; 3],
    pub c_weight: f32,
    pub c_edges: [f32; 2],
    /// Brightness `grain[0] + grain[1] * n3`: fine grain, grass tufts, foliage clumps.
    pub grain: [f32; 2],
    /// Weight of stones (3 per metre, each of its own colour, domed: lit on one side, in its
    /// own shade on the other, dark cracks between), of tyre tracks and of mud patches (darker,
    /// wet and specular).
    pub stones: f32,
    pub tracks: f32,
    pub mud: f32,
    pub coords: Coords,
}

const SOIL_DARK: [f32; 3] = [0.30, 0.23, 0.16];
const SOIL_LIGHT: [f32; 3] = [0.52, 0.42, 0.30];
const SOIL_GREY: [f32; 3] = [0.44, 0.40, 0.35];
const STRAW: [f32; 3] = [0.50, 0.44, 0.27];
const FOLIAGE_DARK: [f32; 3] = [0.10, 0.26, 0.07];
const FOLIAGE_LIGHT: [f32; 3] = [0.26, 0.42, 0.12];
const FOLIAGE_DRY: [f32; 3] = [0.36, 0.38, 0.14];

/// A flat colour with a little grain.
const fn plain(colour: [f32; 3], grain: f32) -> MaterialLook {
    MaterialLook {
        a: colour,
        b: colour,
        c: colour,
        freq: [1.0, 1.0, 9.0],
        c_weight: 0.0,
        c_edges: [0.0, 1.0],
        grain: [1.0 - grain * 0.5, grain],
        stones: 0.0,
        tracks: 0.0,
        mud: 0.0,
        coords: Coords::Ground,
    }
}

/// The look of material `id` (see [`material`]).
pub fn look(id: u32) -> MaterialLook {
    use material::*;
    let soil = MaterialLook {
        a: SOIL_DARK,
        b: SOIL_LIGHT,
        c: SOIL_GREY,
        freq: [0.15, 1.3, 9.0],
        c_weight: 0.5,
        c_edges: [0.0, 1.0],
        grain: [0.94, 0.12],
        stones: 0.0,
        tracks: 0.0,
        mud: 0.0,
        coords: Coords::Ground,
    };
    let foliage = MaterialLook {
        a: FOLIAGE_DARK,
        b: FOLIAGE_LIGHT,
        c: FOLIAGE_DRY,
        freq: [3.0, 0.7, 2.5],
        c_weight: 0.4,
        c_edges: [0.3, 0.8],
        grain: [0.45, 0.8],
        stones: 0.0,
        tracks: 0.0,
        mud: 0.0,
        coords: Coords::Foliage,
    };
    match id {
        // Gravel, dusty (the soil's hues) in large patches.
        ROAD => MaterialLook {
            a: [0.42, 0.40, 0.37],
            b: [0.55, 0.52, 0.47],
            c: [0.48, 0.39, 0.28],
            freq: [1.3, 0.15, 9.0],
            c_weight: 0.4,
            c_edges: [0.35, 0.8],
            grain: [0.85, 0.3],
            ..soil
        },
        // Green and dry (straw, close to the soil) in large patches; tufts with dark gaps.
        GRASS => MaterialLook {
            a: [0.16, 0.34, 0.08],
            b: [0.30, 0.46, 0.14],
            c: STRAW,
            freq: [0.15, 0.06, 7.0],
            c_weight: 0.9,
            c_edges: [0.35, 0.7],
            grain: [0.5, 0.8],
            ..soil
        },
        // Fine grain, tyre tracks, mud.
        DIRT => MaterialLook {
            tracks: 1.0,
            mud: 1.0,
            ..soil
        },
        // Stones of the soil's colours.
        RUBBLE => MaterialLook {
            grain: [0.9, 0.2],
            stones: 1.0,
            ..soil
        },
        // Leaf litter: darker soil with scattered dead leaves.
        VOID => MaterialLook {
            a: [0.24, 0.18, 0.13],
            b: [0.42, 0.34, 0.24],
            c: [0.46, 0.32, 0.14],
            freq: [1.3, 12.0, 9.0],
            c_weight: 1.0,
            c_edges: [0.72, 0.76],
            grain: [0.8, 0.3],
            ..soil
        },
        // Water: the first noise makes some puddles muddy, the other two are its ripples.
        PUDDLE => MaterialLook {
            freq: [0.04, 6.0, 6.0],
            ..soil
        },
        BARK => MaterialLook {
            freq: [1.0, 1.0, 3.0],
            grain: [0.7, 0.5],
            coords: Coords::Bark,
            ..plain([0.30, 0.22, 0.15], 0.5)
        },
        // Broadleaf crowns: large clumps with dark gaps between them.
        LEAVES => foliage,
        NEEDLES => MaterialLook {
            a: [0.06, 0.20, 0.08],
            b: [0.12, 0.30, 0.12],
            freq: [5.0, 0.7, 5.0],
            c_weight: 0.0,
            grain: [0.85, 0.3],
            ..foliage
        },
        // Bushes: the crowns' colours in small dense clumps.
        BUSH => MaterialLook {
            freq: [7.0, 0.7, 9.0],
            grain: [0.7, 0.4],
            ..foliage
        },
        ROCK => MaterialLook {
            a: [0.45, 0.43, 0.40],
            b: [0.58, 0.56, 0.52],
            freq: [3.0, 1.0, 9.0],
            grain: [0.8, 0.3],
            ..plain([0.5, 0.5, 0.5], 0.3)
        },
        LOG => plain([0.36, 0.27, 0.18], 0.3),
        POLE => plain([0.40, 0.32, 0.22], 0.0),
        FENCE => plain([0.55, 0.45, 0.32], 0.2),
        WALL => plain([0.70, 0.66, 0.58], 0.0),
        ROOF => plain([0.45, 0.18, 0.14], 0.0),
        PERSON => plain([0.20, 0.25, 0.55], 0.0),
        VEHICLE => plain([0.65, 0.10, 0.08], 0.0),
        _ => plain([0.5, 0.5, 0.5], 0.0),
    }
}

/// Entries of the shader's material table (material ids are below this).
pub const TABLE_LEN: usize = 32;

/// The table as the shader's uniform reads it: per material six vec4s, `a.rgb, f0`, `b.rgb, f1`,
/// `c.rgb, f2`, `(c_weight, c_edges, grain0)`, `(grain1, stones, tracks, mud)`, `(coords, 0, 0, 0)`.
pub fn table() -> Vec<[f32; 4]> {
    (0..TABLE_LEN as u32)
        .flat_map(|id| {
            let m = look(id);
            let coords = match m.coords {
                Coords::Ground => 0.0,
                Coords::Foliage => 1.0,
                Coords::Bark => 2.0,
            };
            [
                [m.a[0], m.a[1], m.a[2], m.freq[0]],
                [m.b[0], m.b[1], m.b[2], m.freq[1]],
                [m.c[0], m.c[1], m.c[2], m.freq[2]],
                [m.c_weight, m.c_edges[0], m.c_edges[1], m.grain[0]],
                [m.grain[1], m.stones, m.tracks, m.mud],
                [coords, 0.0, 0.0, 0.0],
            ]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_material_id_fits_the_table() {
        assert!(
            material::ALL
                .iter()
                .all(|&(_, id)| id == material::TERRAIN || (id as usize) < TABLE_LEN)
        );
        assert_eq!(table().len(), 6 * TABLE_LEN);
    }

    #[test]
    fn the_soil_classes_share_their_colours() {
        let (dirt, rubble) = (look(material::DIRT), look(material::RUBBLE));
        assert_eq!((dirt.a, dirt.b, dirt.c), (rubble.a, rubble.b, rubble.c));
        assert_eq!(look(material::BUSH).a, look(material::LEAVES).a);
    }
}
