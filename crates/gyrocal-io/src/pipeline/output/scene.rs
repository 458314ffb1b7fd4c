//! The rig and each frame as Foxglove messages (`foxglove::schemas`, protobuf), so that the
//! Foxglove app's 3D and Image panels and rerun draw them: the transform tree (`world` to each
//! camera's optical frame and to each screen; `world` to `model` per frame), each camera's
//! calibration, the screens, markers, beams and spots in 3D, and each camera's blobs and the
//! spots reprojected on its images. Lengths in metres, as those tools expect.

use crate::files::rig::{Rig, ScreenId};
use foxglove::schemas::{
    CameraCalibration, CircleAnnotation, Color, CubePrimitive, FrameTransform, FrameTransforms,
    ImageAnnotations, LinePrimitive, PackedElementField, Point2, Point3, PointCloud,
    PointsAnnotation, Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, TextPrimitive,
    Timestamp, Vector3 as FxVector3, line_primitive, packed_element_field, points_annotation,
};
use gyrocal_core::association::{AssociatedFrame, PixelSpot};
use gyrocal_core::attitude::SPOT_NAMES;
use gyrocal_core::camera::Camera;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// The world frame's id.
pub const WORLD_FRAME: &str = "world";
/// The model's frame id.
pub const MODEL_FRAME: &str = "model";
/// The frame id of screen 1 and screen 2: origin at the screen's centre, x along its
/// horizontal axis, y along its vertical axis, z its normal into the room.
pub const SCREEN_FRAMES: [&str; 2] = ["screen1", "screen2"];

const MM: f64 = 1e-3;
/// Spots, beams: beam A red, beam B blue; blobs green; reprojections yellow.
const BEAM_COLOURS: [Color; 2] = [
    Color {
        r: 0.9,
        g: 0.2,
        b: 0.2,
        a: 1.0,
    },
    Color {
        r: 0.2,
        g: 0.4,
        b: 1.0,
        a: 1.0,
    },
];
const BLOB_COLOUR: Color = Color {
    r: 0.1,
    g: 0.9,
    b: 0.3,
    a: 1.0,
};
const REPROJECTION_COLOUR: Color = Color {
    r: 1.0,
    g: 0.85,
    b: 0.1,
    a: 1.0,
};
const SCREEN_COLOUR: Color = Color {
    r: 0.85,
    g: 0.85,
    b: 0.8,
    a: 0.35,
};
const MARKER_COLOUR: Color = Color {
    r: 1.0,
    g: 0.6,
    b: 0.1,
    a: 1.0,
};

/// The Foxglove time of a stamp (ns since the epoch; clamped to what it holds, 1970 to 2106).
pub fn fox_time(ns: i128) -> Timestamp {
    let ns = ns.clamp(0, i128::from(u32::MAX) * 1_000_000_000 + 999_999_999);
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn point(p: &Vector3<f64>) -> Point3 {
    Point3 {
        x: p.x * MM,
        y: p.y * MM,
        z: p.z * MM,
    }
}

fn vector(p: &Vector3<f64>) -> FxVector3 {
    FxVector3 {
        x: p.x * MM,
        y: p.y * MM,
        z: p.z * MM,
    }
}

/// The quaternion (x, y, z, w) of a rotation matrix.
pub fn quaternion(m: &Matrix3<f64>) -> Quaternion {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*m));
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

fn pose(position: &Vector3<f64>, orientation: &Matrix3<f64>) -> Pose {
    Pose {
        position: Some(vector(position)),
        orientation: Some(quaternion(orientation)),
    }
}

/// A screen's axes as the columns of its frame's orientation in the world.
fn screen_axes(rig: &Rig, id: ScreenId) -> Matrix3<f64> {
    let s = rig.screen(id);
    let (h, v) = s.axes();
    Matrix3::from_columns(&[h, v, s.unit_normal()])
}

const SCREENS: [ScreenId; 2] = [ScreenId::Screen1, ScreenId::Screen2];

/// The rig's static transforms: `world` to each camera's optical frame (x right, y down, z
/// along the optical axis, at the optical centre: the calibrated pose) and to each screen.
pub fn rig_transforms(rig: &Rig, cameras: &[Camera], stamp: Timestamp) -> FrameTransforms {
    let cams = rig.cameras.iter().zip(cameras).map(|(rc, c)| {
        let r = c.rotation.transpose();
        FrameTransform {
            timestamp: Some(stamp),
            parent_frame_id: WORLD_FRAME.into(),
            child_frame_id: rc.id.clone(),
            translation: Some(vector(&c.centre_in_world())),
            rotation: Some(quaternion(&r)),
        }
    });
    let screens = SCREENS.iter().zip(SCREEN_FRAMES).map(|(&id, frame)| {
        let s = rig.screen(id);
        FrameTransform {
            timestamp: Some(stamp),
            parent_frame_id: WORLD_FRAME.into(),
            child_frame_id: frame.into(),
            translation: Some(vector(&s.centre())),
            rotation: Some(quaternion(&screen_axes(rig, id))),
        }
    });
    FrameTransforms {
        transforms: cams.chain(screens).collect(),
    }
}

/// A camera's calibration as Foxglove's pinhole-plus-`plumb_bob` model, from
/// [`Camera::to_camera_info`]: Tsai's one radial term converted to OpenCV's, whose worst pixel
/// error over the image that function reports. `frame_id` is the camera's id.
pub fn camera_calibration(id: &str, camera: &Camera, stamp: Timestamp) -> CameraCalibration {
    let info = camera.to_camera_info();
    CameraCalibration {
        timestamp: Some(stamp),
        frame_id: id.into(),
        width: info.width,
        height: info.height,
        distortion_model: info.distortion_model.into(),
        d: info.d.to_vec(),
        k: info.k.to_vec(),
        r: info.r.to_vec(),
        p: info.p.to_vec(),
    }
}

/// The rig in 3D: each screen as a thin translucent slab in its own frame, labelled, and the
/// surveyed markers as small spheres in `world`.
pub fn rig_scene(rig: &Rig, stamp: Timestamp) -> SceneUpdate {
    let mut entities: Vec<SceneEntity> = SCREENS
        .iter()
        .zip(SCREEN_FRAMES)
        .map(|(&id, frame)| {
            let s = rig.screen(id);
            SceneEntity {
                timestamp: Some(stamp),
                frame_id: frame.into(),
                id: frame.into(),
                frame_locked: true,
                cubes: vec![CubePrimitive {
                    pose: Some(pose(&Vector3::zeros(), &Matrix3::identity())),
                    size: Some(FxVector3 {
                        x: s.width_mm * MM,
                        y: s.height_mm * MM,
                        z: 0.002,
                    }),
                    color: Some(SCREEN_COLOUR),
                }],
                texts: vec![TextPrimitive {
                    pose: Some(pose(
                        &Vector3::new(0.0, -0.5 * s.height_mm - 100.0, 0.0),
                        &Matrix3::identity(),
                    )),
                    billboard: true,
                    font_size: 14.0,
                    scale_invariant: true,
                    color: Some(SCREEN_COLOUR),
                    text: frame.into(),
                }],
                ..SceneEntity::default()
            }
        })
        .collect();
    let markers = rig.all_markers();
    if !markers.is_empty() {
        entities.push(SceneEntity {
            timestamp: Some(stamp),
            frame_id: WORLD_FRAME.into(),
            id: "markers".into(),
            frame_locked: true,
            spheres: markers
                .iter()
                .map(|m| SpherePrimitive {
                    pose: Some(pose(&Vector3::from(m.world_mm), &Matrix3::identity())),
                    size: Some(FxVector3 {
                        x: 0.02,
                        y: 0.02,
                        z: 0.02,
                    }),
                    color: Some(MARKER_COLOUR),
                })
                .collect(),
            ..SceneEntity::default()
        });
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

/// A point cloud of float32 `x, y, z` (m) in `frame_id`: what rerun draws as points.
pub fn point_cloud(frame_id: &str, stamp: Timestamp, points: &[Vector3<f64>]) -> PointCloud {
    let fields = ["x", "y", "z"]
        .iter()
        .enumerate()
        .map(|(i, n)| PackedElementField {
            name: (*n).into(),
            offset: 4 * i as u32,
            r#type: packed_element_field::NumericType::Float32 as i32,
        })
        .collect();
    let mut data = Vec::with_capacity(12 * points.len());
    for p in points {
        for v in [p.x, p.y, p.z] {
            data.extend_from_slice(&((v * MM) as f32).to_le_bytes());
        }
    }
    PointCloud {
        timestamp: Some(stamp),
        frame_id: frame_id.into(),
        pose: Some(pose(&Vector3::zeros(), &Matrix3::identity())),
        point_stride: 12,
        fields,
        data: data.into(),
    }
}

/// The screens' outlines as points every 50 mm (the screens in rerun, which draws no scene
/// primitives), in `world`.
pub fn screen_outlines(rig: &Rig) -> Vec<Vector3<f64>> {
    let mut out = Vec::new();
    for id in SCREENS {
        let s = rig.screen(id);
        let (h, v) = s.axes();
        let (hw, hh) = (0.5 * s.width_mm, 0.5 * s.height_mm);
        let c = s.centre();
        let corners = [(-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)];
        for k in 0..4 {
            let (a, b) = (corners[k], corners[(k + 1) % 4]);
            let len = ((b.0 - a.0).hypot(b.1 - a.1)).max(1.0);
            let n = (len / 50.0).ceil() as usize;
            for i in 0..n {
                let t = i as f64 / n as f64;
                out.push(c + h * (a.0 + t * (b.0 - a.0)) + v * (a.1 + t * (b.1 - a.1)));
            }
        }
    }
    out
}

/// One posed frame in 3D: the four spots (spheres, coloured by beam) and the beams through
/// the model (lines A1-A2, B1-B2), replacing the previous frame's (same entity ids).
pub fn frame_scene(a: &AssociatedFrame, stamp: Timestamp) -> SceneUpdate {
    let spots = &a.spots.spots;
    let entity = |id: &str| SceneEntity {
        timestamp: Some(stamp),
        frame_id: WORLD_FRAME.into(),
        id: id.into(),
        ..SceneEntity::default()
    };
    let spheres = spots
        .iter()
        .enumerate()
        .map(|(s, p)| SpherePrimitive {
            pose: Some(pose(p, &Matrix3::identity())),
            size: Some(FxVector3 {
                x: 0.03,
                y: 0.03,
                z: 0.03,
            }),
            color: Some(BEAM_COLOURS[s / 2]),
        })
        .collect();
    let lines = (0..2)
        .map(|b| LinePrimitive {
            r#type: line_primitive::Type::LineStrip as i32,
            pose: Some(pose(&Vector3::zeros(), &Matrix3::identity())),
            thickness: 2.0,
            scale_invariant: true,
            points: vec![point(&spots[2 * b]), point(&spots[2 * b + 1])],
            color: Some(BEAM_COLOURS[b]),
            colors: Vec::new(),
            indices: Vec::new(),
        })
        .collect();
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![
            SceneEntity {
                spheres,
                ..entity("spots")
            },
            SceneEntity {
                lines,
                ..entity("beams")
            },
        ],
    }
}

/// One camera's image of a frame annotated: its blobs (green circles, 3 sigma of the
/// centroid's larger axis, at least 6 px across) and, for a posed frame, the four spots
/// reprojected by its calibration (yellow crosses, labelled with the spots' names) where they
/// fall on its image.
pub fn image_annotations(
    camera: &Camera,
    blobs: &[PixelSpot],
    posed: Option<&AssociatedFrame>,
    stamp: Timestamp,
) -> ImageAnnotations {
    let circles = blobs
        .iter()
        .map(|b| {
            let c = b.covariance;
            let big = 0.5 * (c[(0, 0)] + c[(1, 1)])
                + (0.25 * (c[(0, 0)] - c[(1, 1)]).powi(2) + c[(0, 1)].powi(2)).sqrt();
            CircleAnnotation {
                timestamp: Some(stamp),
                position: Some(Point2 {
                    x: b.pixel.x,
                    y: b.pixel.y,
                }),
                diameter: (6.0 * big.max(0.0).sqrt()).max(6.0),
                thickness: 1.0,
                fill_color: None,
                outline_color: Some(BLOB_COLOUR),
                metadata: Vec::new(),
            }
        })
        .collect();
    let mut points = Vec::new();
    let mut texts = Vec::new();
    if let Some(a) = posed {
        let (w, h) = (
            f64::from(camera.sensor.width),
            f64::from(camera.sensor.height),
        );
        for (s, p) in a.spots.spots.iter().enumerate() {
            let Ok(px) = camera.project(p) else { continue };
            if !(px.x >= -0.5 && px.y >= -0.5 && px.x <= w - 0.5 && px.y <= h - 0.5) {
                continue;
            }
            let arm = 6.0;
            points.push(PointsAnnotation {
                timestamp: Some(stamp),
                r#type: points_annotation::Type::LineList as i32,
                points: vec![
                    Point2 {
                        x: px.x - arm,
                        y: px.y,
                    },
                    Point2 {
                        x: px.x + arm,
                        y: px.y,
                    },
                    Point2 {
                        x: px.x,
                        y: px.y - arm,
                    },
                    Point2 {
                        x: px.x,
                        y: px.y + arm,
                    },
                ],
                outline_color: Some(REPROJECTION_COLOUR),
                outline_colors: Vec::new(),
                fill_color: None,
                thickness: 1.0,
                metadata: Vec::new(),
            });
            texts.push(foxglove::schemas::TextAnnotation {
                timestamp: Some(stamp),
                position: Some(Point2 {
                    x: px.x + arm + 2.0,
                    y: px.y - arm - 2.0,
                }),
                text: SPOT_NAMES[s].into(),
                font_size: 12.0,
                text_color: Some(REPROJECTION_COLOUR),
                background_color: None,
                metadata: Vec::new(),
            });
        }
    }
    ImageAnnotations {
        timestamp: Some(stamp),
        circles,
        points,
        texts,
        metadata: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cameras_transform_puts_its_optical_axis_through_what_it_sees() {
        let rig = Rig::paper();
        let cameras: Vec<Camera> = rig
            .cameras
            .iter()
            .map(|c| c.model.expect("the paper's rig has its cameras"))
            .collect();
        let tf = rig_transforms(&rig, &cameras, fox_time(0));
        assert_eq!(tf.transforms.len(), cameras.len() + 2);
        for (t, c) in tf.transforms.iter().zip(&cameras) {
            let q = t.rotation.unwrap();
            let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
            // The optical frame's z axis in the world is the camera's viewing direction R^T z.
            let z = r * Vector3::z();
            let expected = c.rotation.transpose() * Vector3::z();
            assert!((z - expected).norm() < 1e-12);
            let p = t.translation.unwrap();
            let centre = c.centre_in_world() * MM;
            assert!((Vector3::new(p.x, p.y, p.z) - centre).norm() < 1e-12);
        }
    }

    #[test]
    fn foxglove_times_clamp_to_what_they_hold() {
        assert_eq!(fox_time(-5), Timestamp::new(0, 0));
        assert_eq!(fox_time(1_500_000_001), Timestamp::new(1, 500_000_001));
    }

    #[test]
    fn screen_outlines_lie_on_their_screens() {
        let rig = Rig::paper();
        let pts = screen_outlines(&rig);
        assert!(pts.len() > 40);
        for p in &pts {
            let d = SCREENS
                .iter()
                .map(|&id| {
                    let s = rig.screen(id);
                    (p - s.centre()).dot(&s.unit_normal()).abs()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(d < 1e-9);
        }
    }
}
