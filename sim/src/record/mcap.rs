//! MCAP recordings with Foxglove's well-known schemas (protobuf, from the `foxglove` crate), so
//! a recording opens in Foxglove with everything shown; and the reader back into [`Frame`]s.
//!
//! Topics (log time = simulated time): `/lidar/points` (foxglove.PointCloud: x, y, z,
//! intensity, range, time_offset, ring, column, instance, class), `/camera/image` (RawImage
//! rgb8), `/camera/label` (RawImage mono8, class index), `/camera/label_color` (RawImage rgb8,
//! the class in the paper's palette), `/camera/depth` (RawImage 32FC1, metres),
//! `/camera/calibration` (CameraCalibration), `/tf` (FrameTransforms world -> base -> lidar ->
//! camera), `/pose` (PoseInFrame, the SLAM LiDAR pose), `/pose/exact`, `/bev/truth` (Grid in the
//! LiDAR frame: uint8 class, 255 unknown, and red, green, blue, alpha in the paper's palette).
//!
//! [`Recorder::results`] writes BEV layers only (`ufo-bench run`'s `results/SEQUENCE.mcap`:
//! pseudo-labels, uncertainty, predictions, truth), to open beside the recording.

use std::collections::BTreeMap;
use std::path::Path;

use foxglove::messages::{self as fm, packed_element_field::NumericType};
use foxglove::{Decode, Encode};
use parry3d::math::{Pose, Rot3, Vector};

use crate::bev::BevGrid;
use crate::frame::{BevTruth, Frame};
use crate::sensor::camera::model::CameraModel;
use crate::sensor::camera::render::CameraFrame;
use crate::sensor::lidar::model::{LidarPoint, Scan};

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{file}: {error}")]
    Io { file: String, error: std::io::Error },
    #[error("{file}: not a valid MCAP recording: {error}")]
    Mcap { file: String, error: mcap::McapError },
    #[error("{file}: message {topic} at {log_time_ns} ns does not decode: {message}")]
    Decode {
        file: String,
        topic: String,
        log_time_ns: u64,
        message: String,
    },
    #[error("{file}: {message}")]
    Content { file: String, message: String },
}

/// Bytes per point in `/lidar/points`.
const POINT_STRIDE: u32 = 36;
/// Topics, in writing order.
pub const TOPICS: [&str; 10] = [
    "/lidar/points",
    "/camera/image",
    "/camera/label",
    "/camera/label_color",
    "/camera/depth",
    "/camera/calibration",
    "/tf",
    "/pose",
    "/pose/exact",
    "/bev/truth",
];

fn ts(t: f64) -> fm::Timestamp {
    let ns = (t * 1e9).round().max(0.0) as u64;
    fm::Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn fx_pose(p: &Pose) -> fm::Pose {
    fm::Pose {
        position: Some(fm::Vector3 {
            x: p.translation.x as f64,
            y: p.translation.y as f64,
            z: p.translation.z as f64,
        }),
        orientation: Some(fm::Quaternion {
            x: p.rotation.x as f64,
            y: p.rotation.y as f64,
            z: p.rotation.z as f64,
            w: p.rotation.w as f64,
        }),
    }
}

fn our_pose(p: &fm::Pose) -> Pose {
    let t = p.position.unwrap_or_default();
    let q = p.orientation.unwrap_or(fm::Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    });
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rot3::from_xyzw(q.x as f32, q.y as f32, q.z as f32, q.w as f32),
    )
}

fn transform(t: f64, parent: &str, child: &str, p: &Pose) -> fm::FrameTransform {
    let fp = fx_pose(p);
    fm::FrameTransform {
        timestamp: Some(ts(t)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: fp.position,
        rotation: fp.orientation,
    }
}

fn field(name: &str, offset: u32, ty: NumericType) -> fm::PackedElementField {
    fm::PackedElementField {
        name: name.into(),
        offset,
        r#type: ty as i32,
    }
}

/// A recording being written: to `<path>.tmp`, renamed to `path` by [`Recorder::finish`].
pub struct Recorder {
    path: std::path::PathBuf,
    tmp: std::path::PathBuf,
    writer: mcap::Writer<std::io::BufWriter<std::fs::File>>,
    channels: BTreeMap<String, u16>,
    sequence: u32,
}

/// One value per cell of a BEV layer, our row-major order (rows along x).
pub enum GridValues<'a> {
    /// A class index per cell (`class`, uint8; 255 unknown).
    Class(&'a [u8]),
    /// A number per cell (`value`, float32).
    Scalar(&'a [f32]),
}

/// The colour of a class in the paper's palette, transparent for unknown.
pub fn class_rgba(class: u8) -> [u8; 4] {
    match crate::class::Class::from_index(class) {
        Some(c) => {
            let [r, g, b] = c.color_rgb8();
            [r, g, b, 255]
        }
        None => [0, 0, 0, 0],
    }
}

/// A class layer (`class`, uint8, 255 unknown) coloured in the paper's palette, as [`bev_grid`].
pub fn bev_classes(t: f64, g: &BevGrid, classes: &[u8]) -> fm::Grid {
    bev_grid(t, g, GridValues::Class(classes), |k| {
        class_rgba(classes.get(k).copied().unwrap_or(crate::class::UNKNOWN_LABEL))
    })
}

/// A BEV layer as a foxglove.Grid in the LiDAR frame: the value and `red`, `green`, `blue`,
/// `alpha` (uint8) per cell, so that Foxglove's 3D panel colours it with `rgba-fields`.
/// Foxglove's grid columns run along the frame's x: ours are rows, so the cells are transposed.
pub fn bev_grid(t: f64, g: &BevGrid, values: GridValues, rgba: impl Fn(usize) -> [u8; 4]) -> fm::Grid {
    let (rows, cols) = (g.rows(), g.cols());
    let (name, ty, width) = match values {
        GridValues::Class(_) => ("class", NumericType::Uint8, 1),
        GridValues::Scalar(_) => ("value", NumericType::Float32, 4),
    };
    let stride = width + 4;
    let mut cells = vec![0u8; rows * cols * stride];
    for r in 0..rows {
        for col in 0..cols {
            let ours = r * cols + col;
            let at = (col * rows + r) * stride;
            match values {
                GridValues::Class(v) => cells[at] = v.get(ours).copied().unwrap_or(crate::class::UNKNOWN_LABEL),
                GridValues::Scalar(v) => {
                    cells[at..at + 4].copy_from_slice(&v.get(ours).copied().unwrap_or(f32::NAN).to_le_bytes())
                }
            }
            cells[at + width..at + stride].copy_from_slice(&rgba(ours));
        }
    }
    fm::Grid {
        timestamp: Some(ts(t)),
        frame_id: "lidar".into(),
        pose: Some(fx_pose(&Pose::from_translation(Vector::new(g.x_min_m, g.y_min_m, 0.0)))),
        column_count: rows as u32,
        cell_size: Some(fm::Vector2 {
            x: g.cell_size_m as f64,
            y: g.cell_size_m as f64,
        }),
        row_stride: (rows * stride) as u32,
        cell_stride: stride as u32,
        fields: vec![
            field(name, 0, ty),
            field("red", width as u32, NumericType::Uint8),
            field("green", width as u32 + 1, NumericType::Uint8),
            field("blue", width as u32 + 2, NumericType::Uint8),
            field("alpha", width as u32 + 3, NumericType::Uint8),
        ],
        data: cells.into(),
    }
}

impl Recorder {
    /// Starts a file of BEV layers only (channels are added as [`Recorder::put_grid`] meets
    /// their topics).
    pub fn results(path: &Path) -> Result<Recorder, RecordError> {
        let file = path.display().to_string();
        let tmp = crate::fs::temporary_path(path);
        let f = std::fs::File::create(&tmp).map_err(|error| RecordError::Io {
            file: tmp.display().to_string(),
            error,
        })?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .profile("")
            .library("ufo-bench")
            .create(std::io::BufWriter::new(f))
            .map_err(|error| RecordError::Mcap { file, error })?;
        Ok(Recorder {
            path: path.to_path_buf(),
            tmp,
            writer,
            channels: BTreeMap::new(),
            sequence: 0,
        })
    }

    /// Appends a grid on `topic` (its channel added on first use).
    pub fn put_grid(&mut self, topic: &str, t: f64, grid: &fm::Grid) -> Result<(), RecordError> {
        self.put(topic, t, grid)
    }

    /// Adds the channel of `topic` with the schema of `M` (the writer reuses a schema added
    /// before).
    fn add_channel<M: Encode>(&mut self, topic: &str) -> Result<u16, RecordError> {
        let mcap_error = |error| RecordError::Mcap {
            file: self.path.display().to_string(),
            error,
        };
        let schema = M::get_schema().expect("foxglove's messages have schemas");
        let sid = self
            .writer
            .add_schema(&schema.name, &schema.encoding, &schema.data)
            .map_err(mcap_error)?;
        let id = self
            .writer
            .add_channel(sid, topic, &M::get_message_encoding(), &BTreeMap::new())
            .map_err(mcap_error)?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Starts a recording.
    pub fn create(path: &Path) -> Result<Recorder, RecordError> {
        // Every topic's channel up front, in writing order, whether or not it gets messages.
        let mut r = Recorder::results(path)?;
        r.add_channel::<fm::PointCloud>("/lidar/points")?;
        for t in ["/camera/image", "/camera/label", "/camera/label_color", "/camera/depth"] {
            r.add_channel::<fm::RawImage>(t)?;
        }
        r.add_channel::<fm::CameraCalibration>("/camera/calibration")?;
        r.add_channel::<fm::FrameTransforms>("/tf")?;
        for t in ["/pose", "/pose/exact"] {
            r.add_channel::<fm::PoseInFrame>(t)?;
        }
        r.add_channel::<fm::Grid>("/bev/truth")?;
        Ok(r)
    }

    fn put<M: Encode>(&mut self, topic: &str, t: f64, message: &M) -> Result<(), RecordError> {
        let mut buf = Vec::with_capacity(message.encoded_len().unwrap_or(256));
        message.encode(&mut buf).map_err(|e| RecordError::Content {
            file: self.path.display().to_string(),
            message: format!("encoding {topic}: {e}"),
        })?;
        let channel_id = match self.channels.get(topic) {
            Some(&id) => id,
            None => self.add_channel::<M>(topic)?,
        };
        let ns = (t * 1e9).round().max(0.0) as u64;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: ns,
            publish_time: ns,
        };
        self.sequence += 1;
        self.writer
            .write_to_known_channel(&header, &buf)
            .map_err(|error| RecordError::Mcap {
                file: self.path.display().to_string(),
                error,
            })
    }

    /// Appends one frame on every topic.
    pub fn write(&mut self, frame: &Frame, base_from_lidar: &Pose) -> Result<(), RecordError> {
        let t = frame.stamp_s;
        let mut data = Vec::with_capacity(frame.scan.points.len() * POINT_STRIDE as usize);
        for p in &frame.scan.points {
            for v in [p.x, p.y, p.z, p.intensity, p.range_m, p.time_offset_s] {
                data.extend_from_slice(&v.to_le_bytes());
            }
            data.extend_from_slice(&p.ring.to_le_bytes());
            data.extend_from_slice(&p.column.to_le_bytes());
            data.extend_from_slice(&p.instance_id.to_le_bytes());
            data.extend_from_slice(&[p.class, 0, 0, 0]);
        }
        let cloud = fm::PointCloud {
            timestamp: Some(ts(t)),
            frame_id: "lidar".into(),
            pose: Some(fx_pose(&Pose::IDENTITY)),
            point_stride: POINT_STRIDE,
            fields: vec![
                field("x", 0, NumericType::Float32),
                field("y", 4, NumericType::Float32),
                field("z", 8, NumericType::Float32),
                field("intensity", 12, NumericType::Float32),
                field("range", 16, NumericType::Float32),
                field("time_offset", 20, NumericType::Float32),
                field("ring", 24, NumericType::Uint16),
                field("column", 26, NumericType::Uint16),
                field("instance", 28, NumericType::Uint32),
                field("class", 32, NumericType::Uint8),
            ],
            data: data.into(),
        };
        self.put("/lidar/points", t, &cloud)?;
        let img = &frame.image;
        let raw = |encoding: &str, step: u32, data: Vec<u8>| fm::RawImage {
            timestamp: Some(ts(t)),
            frame_id: "camera".into(),
            width: img.width,
            height: img.height,
            encoding: encoding.into(),
            step,
            data: data.into(),
        };
        self.put("/camera/image", t, &raw("rgb8", img.width * 3, img.rgb.clone()))?;
        self.put("/camera/label", t, &raw("mono8", img.width, img.label.clone()))?;
        let colour: Vec<u8> = img
            .label
            .iter()
            .flat_map(|&c| {
                let [r, g, b, _] = class_rgba(c);
                [r, g, b]
            })
            .collect();
        self.put("/camera/label_color", t, &raw("rgb8", img.width * 3, colour))?;
        let depth: Vec<u8> = img.depth_m.iter().flat_map(|d| d.to_le_bytes()).collect();
        self.put("/camera/depth", t, &raw("32FC1", img.width * 4, depth))?;
        let c = &frame.camera;
        let k = [c.fx_px, 0.0, c.cx_px, 0.0, c.fy_px, c.cy_px, 0.0, 0.0, 1.0]
            .map(|v| v as f64)
            .to_vec();
        let p = c.k_3x4().iter().flatten().map(|&v| v as f64).collect();
        let calib = fm::CameraCalibration {
            timestamp: Some(ts(t)),
            frame_id: "camera".into(),
            width: c.width_px,
            height: c.height_px,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k,
            r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p,
        };
        self.put("/camera/calibration", t, &calib)?;
        let exact = frame.exact_world_from_lidar.unwrap_or(frame.slam_world_from_lidar);
        let tf = fm::FrameTransforms {
            transforms: vec![
                transform(t, "world", "base", &(exact * base_from_lidar.inverse())),
                transform(t, "base", "lidar", base_from_lidar),
                transform(t, "lidar", "camera", &c.lidar_from_optical),
            ],
        };
        self.put("/tf", t, &tf)?;
        self.put(
            "/pose",
            t,
            &fm::PoseInFrame {
                timestamp: Some(ts(t)),
                frame_id: "world".into(),
                pose: Some(fx_pose(&frame.slam_world_from_lidar)),
            },
        )?;
        if let Some(e) = frame.exact_world_from_lidar {
            self.put(
                "/pose/exact",
                t,
                &fm::PoseInFrame {
                    timestamp: Some(ts(t)),
                    frame_id: "world".into(),
                    pose: Some(fx_pose(&e)),
                },
            )?;
        }
        if let Some(truth) = &frame.bev_truth {
            self.put("/bev/truth", t, &bev_classes(t, &truth.grid, &truth.labels))?;
        }
        Ok(())
    }

    /// Gives the recording up: the temporary file is removed.
    pub fn abandon(self) {
        drop(self.writer);
        let _ = std::fs::remove_file(&self.tmp);
    }

    /// Finishes the file and renames it into place.
    pub fn finish(mut self) -> Result<(), RecordError> {
        let file = self.path.display().to_string();
        self.writer.finish().map_err(|error| RecordError::Mcap {
            file: file.clone(),
            error,
        })?;
        drop(self.writer);
        std::fs::rename(&self.tmp, &self.path).map_err(|error| RecordError::Io { file, error })
    }
}

fn decode<M: Decode>(file: &str, m: &mcap::Message) -> Result<M, RecordError> {
    M::decode(&m.data[..]).map_err(|e| RecordError::Decode {
        file: file.into(),
        topic: m.channel.topic.clone(),
        log_time_ns: m.log_time,
        message: e.to_string(),
    })
}

/// Reads a recording back into frames. Chunk CRCs are checked; a truncated or corrupt file is
/// an error naming the file.
pub fn read(path: &Path) -> Result<Vec<Frame>, RecordError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|error| RecordError::Io {
        file: file.clone(),
        error,
    })?;
    read_bytes(&bytes, &file)
}

/// As [`read`], from bytes already in memory; `file` names them in errors.
pub fn read_bytes(bytes: &[u8], file: &str) -> Result<Vec<Frame>, RecordError> {
    let mcap_err = |error| RecordError::Mcap {
        file: file.into(),
        error,
    };
    let content = |message: String| RecordError::Content {
        file: file.into(),
        message,
    };
    // A record's length comes from the file: a corrupt one must be an error, not an
    // allocation of exabytes (mcap's `MessageStream` sets no limit inside chunks). A record
    // (after decompression) may exceed the file's size, not by 16 times nor by gigabytes.
    let limit = bytes.len().saturating_mul(16).clamp(64 << 20, 2 << 30);
    let options = mcap::sans_io::LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_record_length_limit(limit);
    let stream = mcap::io::MessageReader::new_with_options(std::io::Cursor::new(bytes), options);
    let mut frames: BTreeMap<u64, PartialFrame> = BTreeMap::new();
    for m in stream {
        let m = m.map_err(mcap_err)?;
        let f = frames.entry(m.log_time).or_default();
        match m.channel.topic.as_str() {
            "/lidar/points" => f.cloud = Some(decode(file, &m)?),
            "/camera/image" => f.image = Some(decode(file, &m)?),
            "/camera/label" => f.label = Some(decode(file, &m)?),
            "/camera/depth" => f.depth = Some(decode(file, &m)?),
            "/camera/calibration" => f.calib = Some(decode(file, &m)?),
            "/tf" => f.tf = Some(decode(file, &m)?),
            "/pose" => f.pose = Some(decode(file, &m)?),
            "/pose/exact" => f.exact = Some(decode(file, &m)?),
            "/bev/truth" => f.grid = Some(decode(file, &m)?),
            _ => {}
        }
    }
    frames
        .into_iter()
        .enumerate()
        .map(|(index, (ns, f))| f.build(index as u32, ns).map_err(content))
        .collect()
}

#[derive(Default)]
struct PartialFrame {
    cloud: Option<fm::PointCloud>,
    image: Option<fm::RawImage>,
    label: Option<fm::RawImage>,
    depth: Option<fm::RawImage>,
    calib: Option<fm::CameraCalibration>,
    tf: Option<fm::FrameTransforms>,
    pose: Option<fm::PoseInFrame>,
    exact: Option<fm::PoseInFrame>,
    grid: Option<fm::Grid>,
}

impl PartialFrame {
    fn build(self, index: u32, ns: u64) -> Result<Frame, String> {
        let at = format!("frame at {ns} ns");
        let cloud = self.cloud.ok_or(format!("{at}: no /lidar/points"))?;
        if cloud.point_stride != POINT_STRIDE || cloud.data.len() % POINT_STRIDE as usize != 0 {
            return Err(format!(
                "{at}: /lidar/points has stride {} and {} bytes, expected stride {POINT_STRIDE}",
                cloud.point_stride,
                cloud.data.len()
            ));
        }
        let f32_at = |b: &[u8], o: usize| f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        let points: Vec<LidarPoint> = cloud
            .data
            .chunks_exact(POINT_STRIDE as usize)
            .map(|b| LidarPoint {
                x: f32_at(b, 0),
                y: f32_at(b, 4),
                z: f32_at(b, 8),
                intensity: f32_at(b, 12),
                range_m: f32_at(b, 16),
                time_offset_s: f32_at(b, 20),
                ring: u16::from_le_bytes([b[24], b[25]]),
                column: u16::from_le_bytes([b[26], b[27]]),
                instance_id: u32::from_le_bytes([b[28], b[29], b[30], b[31]]),
                class: b[32],
            })
            .collect();
        let beams = points.iter().map(|p| p.ring as usize + 1).max().unwrap_or(0);
        let columns = points.len().checked_div(beams).unwrap_or(0);
        if beams * columns != points.len() {
            return Err(format!(
                "{at}: /lidar/points has {} points, not a whole number of {beams}-ring columns",
                points.len()
            ));
        }
        let image = self.image.ok_or(format!("{at}: no /camera/image"))?;
        let label = self.label.ok_or(format!("{at}: no /camera/label"))?;
        let (w, h) = (image.width, image.height);
        let pixels = w as u64 * h as u64;
        if image.data.len() as u64 != pixels * 3 || label.data.len() as u64 != pixels {
            return Err(format!(
                "{at}: /camera/image has {} bytes and /camera/label {} for {w} x {h} pixels",
                image.data.len(),
                label.data.len()
            ));
        }
        if label.width != w || label.height != h {
            return Err(format!(
                "{at}: /camera/label is {} x {}, the image {w} x {h}",
                label.width, label.height
            ));
        }
        if let Some(d) = &self.depth
            && d.data.len() as u64 != pixels * 4
        {
            return Err(format!(
                "{at}: /camera/depth has {} bytes for {w} x {h} pixels",
                d.data.len()
            ));
        }
        let depth_m = self
            .depth
            .map(|d| {
                d.data
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect()
            })
            .unwrap_or_default();
        let calib = self.calib.ok_or(format!("{at}: no /camera/calibration"))?;
        if calib.k.len() != 9 {
            return Err(format!(
                "{at}: /camera/calibration has {} values in K, expected 9",
                calib.k.len()
            ));
        }
        if calib.width != w || calib.height != h {
            return Err(format!(
                "{at}: /camera/calibration is {} x {}, the image {w} x {h}",
                calib.width, calib.height
            ));
        }
        let tf = self.tf.ok_or(format!("{at}: no /tf"))?;
        let lidar_from_optical = tf
            .transforms
            .iter()
            .find(|t| t.parent_frame_id == "lidar" && t.child_frame_id == "camera")
            .map(|t| {
                our_pose(&fm::Pose {
                    position: t.translation,
                    orientation: t.rotation,
                })
            })
            .ok_or(format!("{at}: /tf has no lidar -> camera"))?;
        let camera = CameraModel {
            width_px: calib.width,
            height_px: calib.height,
            fx_px: calib.k[0] as f32,
            fy_px: calib.k[4] as f32,
            cx_px: calib.k[2] as f32,
            cy_px: calib.k[5] as f32,
            lidar_from_optical,
        };
        let pose = self.pose.and_then(|p| p.pose).ok_or(format!("{at}: no /pose"))?;
        let bev_truth = match self.grid {
            Some(g) => {
                let rows = g.column_count as usize;
                // The class field and the cell stride (1 in recordings of before the colours).
                let stride = (g.cell_stride as usize).max(1);
                let offset = g
                    .fields
                    .iter()
                    .find(|f| f.name == "class")
                    .map_or(0, |f| f.offset as usize);
                if offset >= stride {
                    return Err(format!(
                        "{at}: /bev/truth: class field at byte {offset} of a {stride}-byte cell"
                    ));
                }
                let cols = (g.data.len() / stride).checked_div(rows).unwrap_or(0);
                let cell = g.cell_size.map_or(0.0, |c| c.x as f32);
                let origin = g.pose.map(|p| our_pose(&p).translation).unwrap_or(Vector::ZERO);
                let grid = BevGrid {
                    x_min_m: origin.x,
                    x_max_m: origin.x + rows as f32 * cell,
                    y_min_m: origin.y,
                    y_max_m: origin.y + cols as f32 * cell,
                    cell_size_m: cell,
                };
                grid.check().map_err(|e| format!("{at}: /bev/truth: {e}"))?;
                if rows * cols * stride != g.data.len() || grid.rows() != rows || grid.cols() != cols {
                    return Err(format!(
                        "{at}: /bev/truth has {} cells, not {rows} rows of {} m cells",
                        g.data.len(),
                        cell
                    ));
                }
                let mut labels = vec![0u8; rows * cols];
                for r in 0..rows {
                    for c in 0..cols {
                        labels[r * cols + c] = g.data[(c * rows + r) * stride + offset];
                    }
                }
                Some(BevTruth { grid, labels })
            }
            None => None,
        };
        Ok(Frame {
            index,
            stamp_s: ns as f64 * 1e-9,
            slam_world_from_lidar: our_pose(&pose),
            exact_world_from_lidar: self.exact.and_then(|p| p.pose).map(|p| our_pose(&p)),
            scan: Scan {
                beams,
                columns,
                stamp_s: ns as f64 * 1e-9,
                points,
            },
            image: CameraFrame {
                width: w,
                height: h,
                rgb: image.data.to_vec(),
                label: label.data.to_vec(),
                depth_m,
            },
            camera,
            bev_truth,
        })
    }
}
