//! The image view: one camera's frame at the current time, with the blobs detected in it
//! (crosses) and the triangulated spots reprojected through the camera's model (rings), in a
//! pan-and-zoom scene drawn with nearest-neighbour sampling so that single pixels show.

use crate::data::ViewCamera;
use crate::frames::{FrameImage, FrameSpots};
use egui::{
    Color32, ColorImage, Pos2, Rect, Stroke, TextureHandle, TextureOptions, Ui, Vec2, pos2,
};
use nalgebra::Vector3;

/// Detected centroids' colour.
pub const CENTROID_COLOUR: Color32 = Color32::from_rgb(80, 255, 120);
/// Reprojected spots' colour.
pub const REPROJECTION_COLOUR: Color32 = Color32::from_rgb(255, 80, 200);

/// The image view's state.
pub struct ImageView {
    /// The camera shown (rig order).
    pub camera: usize,
    /// The image last received, or why there is none.
    pub image: Option<Result<FrameImage, String>>,
    texture: Option<(String, i128, TextureHandle)>,
    scene_rect: Rect,
    fitted_for: Option<[usize; 2]>,
}

/// What the image view drew.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ImageDrawn {
    /// An image was shown.
    pub image: bool,
    /// Detected centroids drawn.
    pub centroids: usize,
    /// Reprojected spots drawn.
    pub reprojections: usize,
}

impl Default for ImageView {
    fn default() -> Self {
        ImageView {
            camera: 0,
            image: None,
            texture: None,
            scene_rect: Rect::NOTHING,
            fitted_for: None,
        }
    }
}

impl std::fmt::Debug for ImageView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ImageView")
            .field("camera", &self.camera)
            .field(
                "image",
                &self
                    .image
                    .as_ref()
                    .map(|i| i.as_ref().map(|i| (&i.topic, i.t_ns))),
            )
            .field("scene_rect", &self.scene_rect)
            .finish_non_exhaustive()
    }
}

impl ImageView {
    /// Sets the image received from the frame worker.
    pub fn set_image(&mut self, image: Result<FrameImage, String>) {
        self.image = Some(image);
    }

    /// Draws the camera chooser and the image.
    pub fn show(
        &mut self,
        ui: &mut Ui,
        cameras: &[ViewCamera],
        spots: Option<&FrameSpots>,
    ) -> ImageDrawn {
        let mut drawn = ImageDrawn::default();
        if cameras.is_empty() {
            ui.label("Image: no cameras (no rig file found beside the data; pass --rig).");
            return drawn;
        }
        self.camera = self.camera.min(cameras.len() - 1);
        ui.horizontal(|ui| {
            ui.label("Image of");
            egui::ComboBox::from_id_salt("image-camera")
                .selected_text(&cameras[self.camera].id)
                .show_ui(ui, |ui| {
                    for (i, c) in cameras.iter().enumerate() {
                        ui.selectable_value(&mut self.camera, i, &c.id);
                    }
                });
            match &self.image {
                Some(Ok(img)) => {
                    ui.weak(format!(
                        "{} {}x{}, {}-bit, max {}",
                        img.topic, img.size[0], img.size[1], img.bit_depth, img.max_value
                    ));
                }
                Some(Err(e)) => {
                    ui.colored_label(ui.visuals().error_fg_color, format!("Error: {e}"));
                }
                None => {
                    ui.weak("loading...");
                }
            }
            if ui
                .small_button("fit")
                .on_hover_text("Show the whole image")
                .clicked()
            {
                self.fitted_for = None;
            }
        });
        let cam = &cameras[self.camera];
        let Some(Ok(img)) = &self.image else {
            return drawn;
        };
        if img.topic != cam.topic {
            return drawn;
        }
        let stale = self
            .texture
            .as_ref()
            .is_none_or(|(topic, t, _)| *topic != img.topic || *t != img.t_ns);
        if stale {
            let rgba = ColorImage::from_gray(img.size, &img.grey);
            let tex = ui
                .ctx()
                .load_texture("camera-image", rgba, TextureOptions::NEAREST);
            self.texture = Some((img.topic.clone(), img.t_ns, tex));
        }
        let Some((_, _, tex)) = &self.texture else {
            return drawn;
        };
        let size = Vec2::new(img.size[0] as f32, img.size[1] as f32);
        if self.fitted_for != Some(img.size) {
            self.scene_rect = Rect::from_min_size(Pos2::ZERO, size);
            self.fitted_for = Some(img.size);
        }
        let centroids: Vec<[f64; 2]> = spots
            .and_then(|s| s.blobs.iter().find(|(id, _)| *id == cam.id))
            .map(|(_, b)| b.clone())
            .unwrap_or_default();
        let reprojected: Vec<(String, [f64; 2])> = match (spots, cam.model) {
            (Some(s), Some(model)) => s
                .spots
                .iter()
                .filter(|p| p.screen == cam.screen)
                .filter_map(|p| {
                    let q = model.project(&Vector3::from(p.position_mm)).ok()?;
                    Some((p.name.clone(), [q.x, q.y]))
                })
                .collect(),
            _ => Vec::new(),
        };
        let frame = egui::Frame::canvas(ui.style());
        frame.show(ui, |ui| {
            egui::Scene::new()
                .zoom_range(0.05..=64.0)
                .show(ui, &mut self.scene_rect, |ui| {
                    let rect = Rect::from_min_size(Pos2::ZERO, size);
                    ui.put(rect, egui::Image::new((tex.id(), size)));
                    let painter = ui.painter();
                    // Pixel (u, v) has its centre at (u + 0.5, v + 0.5) of the drawn image.
                    let at = |p: [f64; 2]| pos2(p[0] as f32 + 0.5, p[1] as f32 + 0.5);
                    let r = (size.x.max(size.y) / 150.0).max(1.5);
                    for c in &centroids {
                        let p = at(*c);
                        let s = Stroke::new(r * 0.25, CENTROID_COLOUR);
                        painter.line_segment([p - Vec2::new(r, 0.0), p + Vec2::new(r, 0.0)], s);
                        painter.line_segment([p - Vec2::new(0.0, r), p + Vec2::new(0.0, r)], s);
                    }
                    for (name, q) in &reprojected {
                        let p = at(*q);
                        painter.circle_stroke(
                            p,
                            r * 1.6,
                            Stroke::new(r * 0.25, REPROJECTION_COLOUR),
                        );
                        painter.text(
                            p + Vec2::new(r * 2.0, -r * 2.0),
                            egui::Align2::LEFT_BOTTOM,
                            name,
                            egui::FontId::proportional(r * 3.0),
                            REPROJECTION_COLOUR,
                        );
                    }
                });
        });
        drawn.image = true;
        drawn.centroids = centroids.len();
        drawn.reprojections = reprojected.len();
        drawn
    }
}
