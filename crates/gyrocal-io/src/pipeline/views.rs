//! What association needs of a rig: the screens' geometry and which cameras watch each. One
//! frame's blobs (per camera, rig order) are associated and posed here, by the pipeline and by
//! the uncertainty budget, which poses every frame again with the reference's parameters moved.

use crate::files::rig::{Rig, ScreenId};
use gyrocal_core::association::{
    AssociatedFrame, AssociationError, AssociationOptions, PixelSpot, ScreenGeometry, ScreenViews,
    SpotSource, View, associate_frame, repose_frame,
};
use gyrocal_core::attitude::Pose;
use gyrocal_core::camera::Camera;
use nalgebra::Matrix3;

/// The screens' geometry for association.
pub fn screen_geometry(rig: &Rig, id: ScreenId) -> ScreenGeometry {
    let s = rig.screen(id);
    let (h, v) = s.axes();
    ScreenGeometry {
        centre: s.centre(),
        normal: s.unit_normal(),
        horizontal: h,
        vertical: v,
        half_width_mm: 0.5 * s.width_mm,
        half_height_mm: 0.5 * s.height_mm,
    }
}

/// The rig as association sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct RigViews {
    /// The cameras (rig indices) watching screen 1 and screen 2.
    pub screen_cameras: [Vec<usize>; 2],
    /// The screens' geometry.
    pub screens: [ScreenGeometry; 2],
}

impl RigViews {
    /// The views of `rig`; an error names a screen without a camera or with more than
    /// association takes.
    pub fn new(rig: &Rig) -> Result<Self, String> {
        let mut screen_cameras = [Vec::new(), Vec::new()];
        for (i, c) in rig.cameras.iter().enumerate() {
            screen_cameras[usize::from(c.watches == ScreenId::Screen2)].push(i);
        }
        for (s, cams) in screen_cameras.iter().enumerate() {
            if cams.is_empty() || cams.len() > gyrocal_core::association::MAX_SCREEN_VIEWS {
                return Err(format!(
                    "screen{} is watched by {} cameras; attitude needs one or two per screen",
                    s + 1,
                    cams.len()
                ));
            }
        }
        Ok(RigViews {
            screen_cameras,
            screens: [
                screen_geometry(rig, ScreenId::Screen1),
                screen_geometry(rig, ScreenId::Screen2),
            ],
        })
    }

    /// Associates a frame's blobs (per camera, rig order) seen by `cameras` and poses the
    /// model, using `previous` (the last frame's attitude) when the labels need continuity.
    pub fn associate(
        &self,
        cameras: &[Camera],
        blobs: &[Vec<PixelSpot>],
        options: &AssociationOptions,
        previous: Option<&Matrix3<f64>>,
    ) -> Result<AssociatedFrame, AssociationError> {
        self.with_screens(cameras, blobs, |screens| {
            associate_frame(screens, options, previous)
        })
    }

    /// Poses again a frame associated as `sources` say, its spots triangulated from the same
    /// blobs by `cameras` ([`gyrocal_core::association::repose_frame`]).
    pub fn repose(
        &self,
        cameras: &[Camera],
        blobs: &[Vec<PixelSpot>],
        sources: &[SpotSource; 4],
        options: &AssociationOptions,
    ) -> Result<Pose, AssociationError> {
        self.with_screens(cameras, blobs, |screens| {
            repose_frame(screens, sources, options)
        })
    }

    /// `f` of the two screens' views of a frame.
    fn with_screens<T>(
        &self,
        cameras: &[Camera],
        blobs: &[Vec<PixelSpot>],
        f: impl FnOnce(&[ScreenViews<'_>; 2]) -> T,
    ) -> T {
        let views: [Vec<View<'_>>; 2] = [0, 1].map(|s| {
            self.screen_cameras[s]
                .iter()
                .map(|&c| View {
                    camera: &cameras[c],
                    spots: &blobs[c],
                })
                .collect()
        });
        f(&[
            ScreenViews {
                screen: self.screens[0],
                views: &views[0],
            },
            ScreenViews {
                screen: self.screens[1],
                views: &views[1],
            },
        ])
    }
}
