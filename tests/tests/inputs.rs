//! Bad input is an error, never a panic: arbitrary bytes and arbitrary TOML into the scenario
//! parser, arbitrary and mutated recordings into the MCAP reader, arbitrary sequence folders
//! into the RELLIS-3D importer; and every scenario the checker accepts builds its world,
//! drives and scans.

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use proptest::prelude::*;
use sim::drive::{drive, routes};
use sim::record::mcap::{Recorder, read_bytes};
use sim::sensor::lidar::scan::cast_scan;
use sim::simulate::Simulator;
use sim::{LidarModel, Scenario, World};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ufo-bench-inputs-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// Dotted paths of every leaf of the default scenario (what a scenario file can set).
fn scenario_fields() -> &'static [String] {
    static FIELDS: OnceLock<Vec<String>> = OnceLock::new();
    FIELDS.get_or_init(|| {
        fn walk(prefix: &str, v: &toml::Value, out: &mut Vec<String>) {
            match v {
                toml::Value::Table(t) => {
                    for (k, v) in t {
                        let p = if prefix.is_empty() {
                            k.clone()
                        } else {
                            format!("{prefix}.{k}")
                        };
                        walk(&p, v, out);
                    }
                }
                _ => out.push(prefix.to_string()),
            }
        }
        let spec = toml::Value::try_from(Scenario::embedded_default().spec).expect("scenario to TOML");
        let mut out = vec!["name".to_string(), "world.typo_field".to_string(), "drive".to_string()];
        walk("", &spec, &mut out);
        out
    })
}

/// A TOML value of any type, including the awkward ones.
fn any_value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<i64>().prop_map(|v| v.to_string()),
        (-1.0e6f64..1.0e6).prop_map(|v| format!("{v:?}")),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("0".to_string()),
        Just("-1".to_string()),
        Just("1e40".to_string()),
        any::<bool>().prop_map(|b| b.to_string()),
        "[a-z_0-9]{0,12}".prop_map(|s| format!("{s:?}")),
        prop::collection::vec(-100.0f64..100.0, 0..4).prop_map(|v| format!("{v:?}")),
        Just("{}".to_string()),
    ]
}

/// Sets `path` in `doc`, unless a value on the way is not a table.
fn insert(doc: &mut toml::Table, path: &[&str], value: toml::Value) {
    let Some((last, parents)) = path.split_last() else {
        return;
    };
    let mut node = doc;
    for part in parents {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(Default::default()));
        let Some(t) = entry.as_table_mut() else { return };
        node = t;
    }
    node.insert(last.to_string(), value);
}

/// A scenario document: some fields of the schema set to arbitrary values.
fn any_scenario_toml() -> impl Strategy<Value = String> {
    let n = scenario_fields().len();
    prop::collection::vec((0..n, any_value()), 0..12).prop_map(|assignments| {
        let mut doc = toml::Table::new();
        for (i, value) in assignments {
            let path: Vec<&str> = scenario_fields()[i].split('.').collect();
            if let Ok(v) = format!("x = {value}").parse::<toml::Table>() {
                insert(&mut doc, &path, v["x"].clone());
            }
        }
        toml::to_string(&doc).unwrap_or_default()
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn the_scenario_parser_never_panics_on_bytes(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        let _ = Scenario::from_toml_str(&String::from_utf8_lossy(&bytes), "fuzz.toml", "fuzz");
    }

    #[test]
    fn the_scenario_parser_never_panics_on_toml(text in any_scenario_toml()) {
        if let Err(e) = Scenario::from_toml_str(&text, "fuzz.toml", "fuzz") {
            prop_assert!(e.to_string().contains("fuzz.toml"), "errors name the file: {e}");
        }
    }
}

/// A small scenario: the fields that shape the world and the drive, within and beyond range.
fn small_scenario() -> impl Strategy<Value = String> {
    (
        (10.0f32..40.0, 10.0f32..40.0, prop_oneof![Just(0.25f32), Just(0.5), Just(1.0)]),
        (0u32..3, 0u32..4, 1.0f32..8.0, 0.0f32..3.0, 0.1f32..0.45),
        (0.0f32..0.5, 0.0f32..0.2, 0.0f32..0.2, 0.0f32..0.05, 0.0f32..6.0),
        (0.0f32..400.0, 0.0f32..800.0, 0u32..4, 0u32..3, 0u32..3),
        (0u32..4, 0u32..3, 1u32..4, 16u32..64),
    )
        .prop_map(|((sx, sy, cell), (loops, branches, width, shoulder, radius), cover, veg, rest)| {
            let (dirt, rubble, puddle, void, amp) = cover;
            let (trees, bushes, poles, fences, buildings) = veg;
            let (people, vehicles, frames, beams) = rest;
            format!(
                "[world]\nsize_x_m = {sx}\nsize_y_m = {sy}\ncell_size_m = {cell}\n\
                 [world.relief]\namplitude_m = {amp}\nwavelength_m = 20.0\n\
                 [world.coverage]\ndirt = {dirt}\nrubble = {rubble}\npuddle = {puddle}\nvoid = {void}\n\
                 [world.roads]\nloops = {loops}\nbranches = {branches}\nwidth_m = {width}\nshoulder_m = {shoulder}\nloop_radius_frac = {radius}\n\
                 [world.vegetation]\ntree_density_per_ha = {trees}\nbush_density_per_ha = {bushes}\n\
                 [world.objects]\npoles = {poles}\nfences = {fences}\nbuildings = {buildings}\n\
                 [world.actors]\npeople = {people}\nvehicles = {vehicles}\n\
                 [drive]\nframes = {frames}\n\
                 [sensors.lidar]\nbeams = {beams}\ncolumns = 64\n"
            )
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// What the checker accepts, the world builder, the drive and the LiDAR take.
    #[test]
    fn every_accepted_scenario_builds_drives_and_scans(text in small_scenario()) {
        let Ok(scenario) = Scenario::from_toml_str(&text, "small.toml", "small") else { return Ok(()) };
        let spec = &scenario.spec;
        let world = World::generate(&spec.world);
        let lidar = LidarModel::from_spec(&spec.sensors.lidar, spec.drive.frame_rate_hz);
        let route = routes(1, 0).0[0];
        let d = drive(&world, &spec.drive, route, lidar.base_from_lidar, 0);
        prop_assert_eq!(d.frames.len(), spec.drive.frames as usize);
        let pose = d.frames[0].exact_world_from_lidar;
        let scan = cast_scan(&world, &lidar, &|_| pose, 0.0, 1);
        prop_assert_eq!(scan.points.len(), lidar.beams * lidar.columns);
    }
}

/// Three frames of the CI scenario, recorded: the seed of the mutated recordings.
fn recording() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let mut scenario = Scenario::embedded_ci();
        scenario.spec.drive.frames = 3;
        let world = World::generate(&scenario.spec.world);
        let mut sim = Simulator::new(&world, &scenario.spec).expect("a graphics adapter");
        let d = sim.drive(routes(1, 1).0[0], 0);
        let path = scratch("seed").join("seed.mcap");
        let mut r = Recorder::create(&path).expect("create");
        for i in 0..d.frames.len() {
            r.write(&sim.frame(&d, i, 0).expect("frame"), &sim.lidar.base_from_lidar)
                .expect("write");
        }
        r.finish().expect("finish");
        std::fs::read(&path).expect("read back")
    })
}

/// How one message of the seed recording is changed.
#[derive(Clone, Debug)]
enum Mutation {
    Keep,
    Drop,
    /// A field of the decoded message set to `value` (which field follows from `which`).
    Field {
        which: u8,
        value: u32,
    },
    Random(Vec<u8>),
    /// Byte `at` (modulo the length) replaced.
    Byte(usize, u8),
    /// Cut to `keep` bytes (modulo the length).
    Truncate(usize),
}

/// Byte-level damage to a message: it may no longer decode.
fn byte_mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        1 => Just(Mutation::Drop),
        1 => prop::collection::vec(any::<u8>(), 0..64).prop_map(Mutation::Random),
        3 => (any::<usize>(), any::<u8>()).prop_map(|(at, v)| Mutation::Byte(at, v)),
        1 => any::<usize>().prop_map(Mutation::Truncate),
    ]
}

/// A message that still decodes but whose sizes, strides or counts are wrong.
fn field_mutation() -> impl Strategy<Value = Mutation> {
    (any::<u8>(), prop_oneof![0u32..4, 0u32..100_000, any::<u32>()])
        .prop_map(|(which, value)| Mutation::Field { which, value })
}

/// Decodes a message, sets one of its fields (sizes, strides, counts, lengths) and encodes it
/// again: a message that decodes but lies about its shape.
fn mutate_field(topic: &str, data: &[u8], which: u8, value: u32) -> Vec<u8> {
    use foxglove::messages as fm;
    use foxglove::{Decode, Encode};
    fn encode<M: Encode>(m: &M) -> Vec<u8> {
        let mut buf = Vec::new();
        m.encode(&mut buf).expect("encode");
        buf
    }
    let cut = |v: &mut foxglove::bytes::Bytes| v.truncate(value as usize % (v.len() + 1));
    match topic {
        "/lidar/points" => {
            let mut m = fm::PointCloud::decode(data).expect("seed message");
            match which % 3 {
                0 => m.point_stride = value,
                1 => cut(&mut m.data),
                _ => m.fields.truncate(value as usize % 4),
            }
            encode(&m)
        }
        "/camera/image" | "/camera/label" | "/camera/depth" => {
            let mut m = fm::RawImage::decode(data).expect("seed message");
            match which % 4 {
                0 => m.width = value,
                1 => m.height = value,
                2 => m.step = value,
                _ => cut(&mut m.data),
            }
            encode(&m)
        }
        "/camera/calibration" => {
            let mut m = fm::CameraCalibration::decode(data).expect("seed message");
            match which % 3 {
                0 => m.width = value,
                1 => m.height = value,
                _ => m.k.truncate(value as usize % 10),
            }
            encode(&m)
        }
        "/tf" => {
            let mut m = fm::FrameTransforms::decode(data).expect("seed message");
            m.transforms.truncate(value as usize % 3);
            encode(&m)
        }
        "/pose" | "/pose/exact" => {
            let mut m = fm::PoseInFrame::decode(data).expect("seed message");
            if value.is_multiple_of(2) {
                m.pose = None;
            }
            encode(&m)
        }
        "/bev/truth" => {
            let mut m = fm::Grid::decode(data).expect("seed message");
            match which % 4 {
                0 => m.column_count = value,
                1 => {
                    m.cell_size = if value.is_multiple_of(2) {
                        None
                    } else {
                        Some(fm::Vector2 {
                            x: f64::from(value) * 1e-3 - 1.0,
                            y: 0.0,
                        })
                    }
                }
                2 => m.row_stride = value,
                _ => cut(&mut m.data),
            }
            encode(&m)
        }
        _ => data.to_vec(),
    }
}

/// Messages of the seed recording (3 frames of 9 topics); mutation indices are taken modulo it.
const MESSAGES: usize = 27;

/// The seed recording with its messages mutated, re-written as a valid MCAP file (so that
/// the mutations reach the message decoders and the frame checks, past the CRCs).
fn mutated(mutations: &[(usize, Mutation)]) -> Vec<u8> {
    let stream = mcap::MessageStream::new(recording()).expect("seed recording");
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .create(&mut out)
            .expect("writer");
        for (k, m) in stream.enumerate() {
            let m = m.expect("seed message");
            let mut data = m.data.to_vec();
            let mutation = mutations
                .iter()
                .find(|(at, _)| at % MESSAGES == k)
                .map_or(&Mutation::Keep, |m| &m.1);
            match mutation {
                Mutation::Keep => {}
                Mutation::Drop => continue,
                Mutation::Field { which, value } => data = mutate_field(&m.channel.topic, &data, *which, *value),
                Mutation::Random(bytes) => data = bytes.clone(),
                Mutation::Byte(at, v) if !data.is_empty() => {
                    let i = at % data.len();
                    data[i] = *v;
                }
                Mutation::Byte(..) => {}
                Mutation::Truncate(keep) => data.truncate(keep % (data.len() + 1)),
            }
            w.write(&mcap::Message {
                data: Cow::Owned(data),
                ..m
            })
            .expect("write");
        }
        w.finish().expect("finish");
    }
    out.into_inner()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn the_mcap_reader_never_panics_on_bytes(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        prop_assert!(read_bytes(&bytes, "fuzz.mcap").is_err());
    }

    #[test]
    fn the_mcap_reader_never_panics_on_a_corrupt_file(at in any::<usize>(), v in any::<u8>(), cut in any::<usize>()) {
        let mut bytes = recording().to_vec();
        let i = at % bytes.len();
        bytes[i] = v;
        bytes.truncate(bytes.len() - cut % 64);
        let _ = read_bytes(&bytes, "fuzz.mcap");
    }

    #[test]
    fn the_mcap_reader_never_panics_on_damaged_messages(
        mutations in prop::collection::vec((any::<usize>(), byte_mutation()), 1..3)
    ) {
        let _ = read_bytes(&mutated(&mutations), "fuzz.mcap");
    }

    #[test]
    fn the_mcap_reader_rejects_messages_that_lie_about_their_shape(
        mutations in prop::collection::vec((any::<usize>(), field_mutation()), 1..3)
    ) {
        // Either an error naming the file, or frames whose sizes agree with each other.
        match read_bytes(&mutated(&mutations), "fuzz.mcap") {
            Err(e) => prop_assert!(e.to_string().starts_with("fuzz.mcap"), "{e}"),
            Ok(frames) => {
                for f in frames {
                    let pixels = f.image.width as usize * f.image.height as usize;
                    prop_assert_eq!(f.image.rgb.len(), 3 * pixels);
                    prop_assert_eq!(f.image.label.len(), pixels);
                    prop_assert!(f.image.depth_m.is_empty() || f.image.depth_m.len() == pixels);
                    prop_assert_eq!((f.camera.width_px, f.camera.height_px), (f.image.width, f.image.height));
                    prop_assert_eq!(f.scan.beams * f.scan.columns, f.scan.points.len());
                    if let Some(truth) = &f.bev_truth {
                        prop_assert_eq!(truth.labels.len(), truth.grid.len());
                    }
                }
            }
        }
    }
}

/// A RELLIS-3D sequence folder with arbitrary contents.
#[derive(Clone, Debug)]
struct RellisFolder {
    poses: String,
    calib: String,
    camera_info: String,
    scans: Vec<Vec<u8>>,
    labels: Vec<Option<Vec<u8>>>,
    images: Vec<(u32, u32)>,
    label_images: Vec<Option<(u32, u32)>>,
}

fn line(numbers: usize) -> impl Strategy<Value = String> {
    prop_oneof![
        prop::collection::vec(-10.0f32..10.0, numbers).prop_map(|v| v
            .iter()
            .map(f32::to_string)
            .collect::<Vec<_>>()
            .join(" ")),
        prop::collection::vec(-10.0f32..10.0, 0..20).prop_map(|v| v
            .iter()
            .map(f32::to_string)
            .collect::<Vec<_>>()
            .join(" ")),
        "[ -~]{0,40}",
    ]
}

fn rellis_folder() -> impl Strategy<Value = RellisFolder> {
    (1usize..4).prop_flat_map(|frames| {
        (
            prop::collection::vec(line(12), frames..frames + 2).prop_map(|l| l.join("\n")),
            line(12).prop_map(|l| format!("P0: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: {l}\n")),
            line(4),
            prop::collection::vec(prop::collection::vec(any::<u8>(), 0..400), frames),
            prop::collection::vec(prop::option::of(prop::collection::vec(any::<u8>(), 0..120)), frames),
            prop::collection::vec((1u32..12, 1u32..12), frames),
            prop::collection::vec(prop::option::of((1u32..12, 1u32..12)), frames),
        )
            .prop_map(
                |(poses, calib, camera_info, scans, labels, images, label_images)| RellisFolder {
                    poses,
                    calib,
                    camera_info,
                    scans,
                    labels,
                    images,
                    label_images,
                },
            )
    })
}

fn write_rellis(dir: &Path, f: &RellisFolder) {
    let sub = |name: &str| {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).expect("folder");
        d
    };
    let (bin, label, image, image_label) = (
        sub("os1_cloud_node_kitti_bin"),
        sub("os1_cloud_node_semantickitti_label_id"),
        sub("pylon_camera_node"),
        sub("pylon_camera_node_label_id"),
    );
    std::fs::write(dir.join("poses.txt"), &f.poses).expect("poses");
    std::fs::write(dir.join("calib.txt"), &f.calib).expect("calib");
    std::fs::write(dir.join("camera_info.txt"), &f.camera_info).expect("camera info");
    for (i, scan) in f.scans.iter().enumerate() {
        std::fs::write(bin.join(format!("{i:06}.bin")), scan).expect("scan");
        if let Some(l) = &f.labels[i] {
            std::fs::write(label.join(format!("{i:06}.label")), l).expect("labels");
        }
        let (w, h) = f.images[i];
        image::RgbImage::new(w, h)
            .save(image.join(format!("{i:06}.png")))
            .expect("image");
        if let Some((w, h)) = f.label_images[i] {
            image::GrayImage::new(w, h)
                .save(image_label.join(format!("{i:06}.png")))
                .expect("label image");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn the_rellis_importer_never_panics(folder in rellis_folder(), beams in 0usize..70, rate in prop_oneof![Just(10.0f64), Just(0.0), Just(-1.0), Just(f64::NAN)]) {
        let dir = scratch("rellis");
        write_rellis(&dir, &folder);
        let result = sim::record::rellis::import(&dir, beams, rate);
        if beams == 0 || rate.is_nan() || rate <= 0.0 {
            prop_assert!(result.is_err(), "beams {beams}, rate {rate}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
