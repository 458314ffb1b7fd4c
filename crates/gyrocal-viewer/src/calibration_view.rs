//! The calibration view: per camera, the reprojection residual of every calibration marker as
//! a vector drawn at the marker's centroid over the image area (magnified), and the residual
//! statistics of the camera file. The centroids come from the recording's marker sequence
//! (found again by the loader); without the recording the residuals are shown as a scatter
//! around zero.

use crate::data::ViewCamera;
use egui::{Color32, Ui};
use egui_plot::{Arrows, Legend, Line, MarkerShape, Plot, PlotPoints, Points};
use gyrocal_io::pipeline::markers::CameraMarkers;

/// The calibration view's state.
#[derive(Debug, Clone)]
pub struct CalibrationView {
    /// The camera shown (rig order).
    pub camera: usize,
    /// Magnification of the residual vectors.
    pub scale: f64,
}

impl Default for CalibrationView {
    fn default() -> Self {
        CalibrationView {
            camera: 0,
            scale: 100.0,
        }
    }
}

/// What the calibration view drew.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CalibrationDrawn {
    /// Residual vectors drawn over the image.
    pub vectors: usize,
    /// Residuals drawn as a scatter (no marker positions).
    pub scatter: usize,
}

impl CalibrationView {
    /// Draws the view.
    pub fn show(
        &mut self,
        ui: &mut Ui,
        cameras: &[ViewCamera],
        observations: Option<&[CameraMarkers]>,
    ) -> CalibrationDrawn {
        let mut drawn = CalibrationDrawn::default();
        if cameras.is_empty() {
            ui.label("Calibration: no cameras (no rig file found beside the data; pass --rig).");
            return drawn;
        }
        self.camera = self.camera.min(cameras.len() - 1);
        ui.horizontal(|ui| {
            ui.label("Camera");
            egui::ComboBox::from_id_salt("calibration-camera")
                .selected_text(&cameras[self.camera].id)
                .show_ui(ui, |ui| {
                    for (i, c) in cameras.iter().enumerate() {
                        ui.selectable_value(&mut self.camera, i, &c.id);
                    }
                });
            ui.label("vectors x");
            ui.add(
                egui::DragValue::new(&mut self.scale)
                    .range(1.0..=10000.0)
                    .speed(5.0),
            );
        });
        let cam = &cameras[self.camera];
        ui.weak(format!("model: {}", cam.model_source));
        let Some(rec) = &cam.calibration else {
            ui.label(format!(
                "{}: no calibration record (the camera file beside the data has none, or there \
                 is no <camera id>.json beside it)",
                cam.id
            ));
            return drawn;
        };
        let s = &rec.stats;
        egui::Grid::new("calibration-stats")
            .num_columns(6)
            .show(ui, |ui| {
                for (k, v) in [
                    ("points", format!("{}", s.n)),
                    ("RMS", format!("{:.4} px", s.rms_px)),
                    ("mean", format!("{:.4} px", s.mean_px)),
                    ("std", format!("{:.4} px", s.std_px)),
                    ("max", format!("{:.4} px", s.max_px)),
                    ("sigma", format!("{:.4} px", rec.sigma_px)),
                ] {
                    ui.label(k);
                    ui.strong(v);
                }
                ui.end_row();
                ui.label("rejected");
                ui.strong(format!("{}", rec.rejected.len()));
                ui.label("iterations");
                ui.strong(format!("{}", rec.iterations));
                ui.label("free");
                ui.strong(rec.free.join(" "));
                ui.end_row();
            });
        let obs = observations
            .and_then(|o| o.get(self.camera))
            .filter(|o| o.image.len() == rec.residuals_px.len());
        let h = (ui.available_height() - 8.0).max(120.0);
        let [w, hh] = cam.size.map(f64::from);
        match obs {
            Some(o) => {
                let origins: Vec<[f64; 2]> = o.image.iter().map(|p| [p[0], -p[1]]).collect();
                let tips: Vec<[f64; 2]> = o
                    .image
                    .iter()
                    .zip(&rec.residuals_px)
                    .map(|(p, r)| [p[0] + r[0] * self.scale, -(p[1] + r[1] * self.scale)])
                    .collect();
                drawn.vectors = origins.len();
                Plot::new("calibration-vectors")
                    .height(h)
                    .data_aspect(1.0)
                    .legend(Legend::default())
                    .x_axis_label("u (px)")
                    .y_axis_label("-v (px)")
                    .show(ui, |pu| {
                        pu.line(
                            Line::new(
                                "image border",
                                PlotPoints::new(vec![
                                    [0.0, 0.0],
                                    [w, 0.0],
                                    [w, -hh],
                                    [0.0, -hh],
                                    [0.0, 0.0],
                                ]),
                            )
                            .color(Color32::from_gray(150)),
                        );
                        pu.points(
                            Points::new("marker centroids", PlotPoints::new(origins.clone()))
                                .radius(2.0)
                                .color(Color32::from_rgb(80, 255, 120)),
                        );
                        pu.arrows(
                            Arrows::new(
                                format!("residual x{}", self.scale),
                                PlotPoints::new(origins),
                                PlotPoints::new(tips),
                            )
                            .color(Color32::from_rgb(255, 120, 60)),
                        );
                    });
            }
            None => {
                if observations.is_none() {
                    ui.weak("Marker positions not available (no recording with the calibration sequence): residuals around zero.");
                }
                let pts: Vec<[f64; 2]> = rec.residuals_px.iter().map(|r| [r[0], -r[1]]).collect();
                drawn.scatter = pts.len();
                Plot::new("calibration-scatter")
                    .height(h)
                    .data_aspect(1.0)
                    .x_axis_label("du (px)")
                    .y_axis_label("-dv (px)")
                    .show(ui, |pu| {
                        pu.points(
                            Points::new("residuals", PlotPoints::new(pts))
                                .shape(MarkerShape::Cross)
                                .radius(3.0),
                        );
                    });
            }
        }
        drawn
    }
}
