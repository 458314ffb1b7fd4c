//! The 3D view: the rig's two screens, the cameras' frusta (each reaching its screen), the
//! beams and spots the pose at the current time implies, the measured spots, the model's axes
//! and a fading trail of its origin and nose. Drawn with egui's painter through a pinhole
//! projection of an orbiting eye: no GPU pipeline of its own, so it renders wherever egui
//! does (and in the headless tests).
//!
//! Mouse: drag to orbit, right- or middle-drag (or shift-drag) to pan, wheel to zoom,
//! double-click to reset the view.

use crate::data::{AttitudeTrack, PoseAt, Scene};
use crate::frames::FrameSpots;
use egui::{Color32, Pos2, Rect, Sense, Shape, Stroke, Ui, Vec2, pos2};
use gyrocal_core::attitude::euler_to_matrix;
use nalgebra::{Matrix3, Vector3};

type V3 = Vector3<f64>;

/// Seconds of trail behind the current pose.
pub const TRAIL_S: f64 = 2.0;

/// The orbiting eye.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Orbit {
    /// Azimuth about the world's z axis (rad).
    pub azimuth: f64,
    /// Elevation above the x-y plane (rad).
    pub elevation: f64,
    /// Distance from the target (mm).
    pub distance: f64,
    /// The point looked at (mm).
    pub target: [f64; 3],
}

impl Orbit {
    /// A view of a scene of radius `radius_mm` around `centre`: from the front, above.
    pub fn framing(centre: [f64; 3], radius_mm: f64) -> Self {
        Orbit {
            azimuth: -1.1,
            elevation: 0.45,
            distance: radius_mm * 2.6,
            target: centre,
        }
    }

    fn eye(&self) -> V3 {
        let (ce, se) = (self.elevation.cos(), self.elevation.sin());
        V3::from(self.target)
            + V3::new(ce * self.azimuth.cos(), ce * self.azimuth.sin(), se) * self.distance
    }

    /// The eye's right, up and forward unit vectors.
    fn basis(&self) -> (V3, V3, V3) {
        let f = (V3::from(self.target) - self.eye()).normalize();
        let r = f.cross(&V3::z()).try_normalize(1e-9).unwrap_or_else(V3::x);
        let u = r.cross(&f);
        (r, u, f)
    }
}

/// A projection into a rect.
struct Projector {
    eye: V3,
    r: V3,
    u: V3,
    f: V3,
    focal: f64,
    centre: Pos2,
    near: f64,
}

impl Projector {
    fn new(o: &Orbit, rect: Rect) -> Self {
        let (r, u, f) = o.basis();
        Projector {
            eye: o.eye(),
            r,
            u,
            f,
            // A 45 degree vertical field of view.
            focal: f64::from(rect.height()) / (2.0 * (22.5f64).to_radians().tan()),
            centre: rect.center(),
            near: 1.0,
        }
    }

    fn camera(&self, p: &V3) -> V3 {
        let d = p - self.eye;
        V3::new(d.dot(&self.r), d.dot(&self.u), d.dot(&self.f))
    }

    fn to_screen(&self, c: &V3) -> Pos2 {
        pos2(
            self.centre.x + (self.focal * c.x / c.z) as f32,
            self.centre.y - (self.focal * c.y / c.z) as f32,
        )
    }

    fn point(&self, p: &V3) -> Option<Pos2> {
        let c = self.camera(p);
        (c.z > self.near).then(|| self.to_screen(&c))
    }

    /// A segment clipped to the near plane.
    fn segment(&self, a: &V3, b: &V3) -> Option<[Pos2; 2]> {
        let (mut ca, mut cb) = (self.camera(a), self.camera(b));
        if ca.z <= self.near && cb.z <= self.near {
            return None;
        }
        if ca.z < self.near {
            ca = ca + (cb - ca) * ((self.near - ca.z) / (cb.z - ca.z));
        } else if cb.z < self.near {
            cb = cb + (ca - cb) * ((self.near - cb.z) / (ca.z - cb.z));
        }
        Some([self.to_screen(&ca), self.to_screen(&cb)])
    }
}

/// Colours of the spots' beams: A and B.
pub const BEAM_COLOURS: [Color32; 2] = [
    Color32::from_rgb(255, 90, 60),
    Color32::from_rgb(60, 200, 255),
];

/// The 3D view's state.
#[derive(Debug, Clone, Default)]
pub struct View3d {
    /// The eye, once the scene is known.
    pub orbit: Option<Orbit>,
    /// Whether the eye was framed on a rig (else on the origin, before the rig loaded).
    framed_on_rig: bool,
}

/// What one frame of the 3D view shows: counts, for the tests and the caption.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Drawn {
    /// Screens drawn.
    pub screens: usize,
    /// Camera frusta drawn.
    pub cameras: usize,
    /// Measured spots drawn.
    pub measured_spots: usize,
    /// Spots predicted by the pose drawn.
    pub predicted_spots: usize,
    /// Points of the trail drawn.
    pub trail: usize,
}

/// The world-to-body matrix of a pose.
pub fn pose_matrix(p: &PoseAt) -> Matrix3<f64> {
    euler_to_matrix(p.angles[0], p.angles[1], p.angles[2])
}

fn scene_extent(scene: Option<&Scene>) -> ([f64; 3], f64) {
    let Some(s) = scene else {
        return ([0.0; 3], 1000.0);
    };
    let mut pts: Vec<V3> = Vec::new();
    for sc in [&s.rig.screen1, &s.rig.screen2] {
        pts.extend(sc.corners());
    }
    for c in s.cameras.iter().filter_map(|c| c.model) {
        pts.push(c.centre_in_world());
    }
    let n = pts.len().max(1) as f64;
    let centre = pts.iter().fold(V3::zeros(), |a, p| a + p) / n;
    let radius = pts
        .iter()
        .map(|p| (p - centre).norm())
        .fold(100.0, f64::max);
    (centre.into(), radius)
}

impl View3d {
    /// Draws the view into the space `ui` has left.
    pub fn show(
        &mut self,
        ui: &mut Ui,
        scene: Option<&Scene>,
        track: Option<&AttitudeTrack>,
        pose: Option<PoseAt>,
        separation_mm: f64,
        spots: Option<&FrameSpots>,
    ) -> Drawn {
        let (rect, response) = ui.allocate_exact_size(ui.available_size(), Sense::click_and_drag());
        let (centre, radius) = scene_extent(scene);
        if scene.is_some() && !self.framed_on_rig {
            // The rig arrived after the first frames: frame it.
            self.orbit = None;
            self.framed_on_rig = true;
        }
        let orbit = self
            .orbit
            .get_or_insert_with(|| Orbit::framing(centre, radius));
        // Interaction.
        let pan = response.dragged_by(egui::PointerButton::Secondary)
            || response.dragged_by(egui::PointerButton::Middle)
            || (response.dragged_by(egui::PointerButton::Primary)
                && ui.input(|i| i.modifiers.shift));
        let delta = response.drag_delta();
        if pan {
            let (r, u, _) = orbit.basis();
            let scale = orbit.distance / (f64::from(rect.height()) * 1.2);
            let t = V3::from(orbit.target) - r * f64::from(delta.x) * scale
                + u * f64::from(delta.y) * scale;
            orbit.target = t.into();
        } else if response.dragged_by(egui::PointerButton::Primary) {
            orbit.azimuth -= f64::from(delta.x) * 0.008;
            orbit.elevation = (orbit.elevation + f64::from(delta.y) * 0.008).clamp(-1.5, 1.5);
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                orbit.distance = (orbit.distance * (-f64::from(scroll) * 0.002).exp())
                    .clamp(radius * 0.05, radius * 50.0);
            }
        }
        if response.double_clicked() {
            *orbit = Orbit::framing(centre, radius);
        }
        let proj = Projector::new(orbit, rect);
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 0.0, Color32::from_rgb(18, 20, 26));
        let mut drawn = Drawn::default();
        let line = |a: &V3, b: &V3, stroke: Stroke| {
            if let Some(s) = proj.segment(a, b) {
                painter.line_segment(s, stroke);
            }
        };
        let text = |p: &V3, s: &str, c: Color32| {
            if let Some(q) = proj.point(p) {
                painter.text(
                    q,
                    egui::Align2::LEFT_BOTTOM,
                    s,
                    egui::FontId::proportional(12.0),
                    c,
                );
            }
        };

        // The world's axes at the origin, for orientation.
        let axis_len = radius * 0.12;
        for (k, c) in [
            Color32::RED,
            Color32::GREEN,
            Color32::from_rgb(80, 120, 255),
        ]
        .into_iter()
        .enumerate()
        {
            let mut e = V3::zeros();
            e[k] = axis_len;
            line(&V3::zeros(), &e, Stroke::new(1.0, c.gamma_multiply(0.5)));
        }

        if let Some(s) = scene {
            for (name, sc) in [("screen 1", &s.rig.screen1), ("screen 2", &s.rig.screen2)] {
                let c = sc.corners();
                let pts: Option<Vec<Pos2>> = c.iter().map(|p| proj.point(p)).collect();
                if let Some(pts) = pts {
                    painter.add(Shape::convex_polygon(
                        pts,
                        Color32::from_rgba_unmultiplied(200, 200, 220, 18),
                        Stroke::new(1.5, Color32::from_gray(170)),
                    ));
                } else {
                    for i in 0..4 {
                        line(
                            &c[i],
                            &c[(i + 1) % 4],
                            Stroke::new(1.5, Color32::from_gray(170)),
                        );
                    }
                }
                text(&c[3], name, Color32::from_gray(190));
                drawn.screens += 1;
            }
            for cam in &s.cameras {
                let Some(m) = cam.model else { continue };
                let o = m.centre_in_world();
                let screen = if cam.screen == 1 {
                    &s.rig.screen1
                } else {
                    &s.rig.screen2
                };
                let (w, h) = (f64::from(cam.size[0]) - 1.0, f64::from(cam.size[1]) - 1.0);
                let corners = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]].map(|[u, v]| {
                    let ray = m.back_project(&nalgebra::Vector2::new(u, v));
                    screen
                        .intersect(&ray.origin, &ray.direction)
                        .filter(|p| (p - o).dot(&ray.direction) > 0.0)
                        .unwrap_or(o + ray.direction * radius * 0.3)
                });
                // A short pyramid at the camera, and its footprint on the screen, faint: four
                // full-length frusta would hide the rest.
                let colour = Color32::from_rgb(240, 200, 80);
                let near = corners.map(|c| o + (c - o) * 0.15);
                let stroke = Stroke::new(1.0, colour);
                let faint = Stroke::new(1.0, colour.gamma_multiply(0.3));
                for i in 0..4 {
                    line(&o, &near[i], stroke);
                    line(&near[i], &near[(i + 1) % 4], stroke);
                    line(&near[i], &corners[i], faint);
                    line(&corners[i], &corners[(i + 1) % 4], faint);
                }
                text(&o, &cam.id, Color32::from_rgb(240, 200, 80));
                drawn.cameras += 1;
            }
        }

        // The trail: origin and nose over the last seconds, fading with age.
        if let (Some(track), Some(p)) = (track, pose) {
            let s = &track.series;
            let i1 = s.index_at(p.t);
            let i0 = s.index_at(p.t - TRAIL_S);
            let step = ((i1 - i0) / 200).max(1);
            let nose = axis_len * 1.5;
            let mut prev: Option<(V3, V3)> = None;
            for i in (i0..=i1).step_by(step) {
                let Some(q) = track.pose(i) else { break };
                let b = pose_matrix(&q);
                let o = V3::from(q.origin);
                let tip = o + b.transpose() * V3::y() * nose;
                if let Some((po, pt)) = prev {
                    let age = ((p.t - q.t) / TRAIL_S).clamp(0.0, 1.0) as f32;
                    let alpha = 1.0 - age;
                    line(
                        &po,
                        &o,
                        Stroke::new(1.5, Color32::WHITE.gamma_multiply(alpha)),
                    );
                    line(
                        &pt,
                        &tip,
                        Stroke::new(1.5, Color32::from_rgb(120, 255, 160).gamma_multiply(alpha)),
                    );
                }
                prev = Some((o, tip));
                drawn.trail += 1;
            }
        }

        if let Some(p) = pose {
            let b = pose_matrix(&p);
            let o = V3::from(p.origin);
            for (k, c) in [
                Color32::RED,
                Color32::GREEN,
                Color32::from_rgb(80, 120, 255),
            ]
            .into_iter()
            .enumerate()
            {
                let mut e = V3::zeros();
                e[k] = 1.0;
                line(
                    &o,
                    &(o + b.transpose() * e * axis_len * 1.5),
                    Stroke::new(3.0, c),
                );
            }
            if let Some(s) = scene
                && let Some((pred, _)) = s.rig.beam_spots(&b, &o, separation_mm)
            {
                for beam in 0..2 {
                    let c = BEAM_COLOURS[beam];
                    line(
                        &pred[2 * beam],
                        &pred[2 * beam + 1],
                        Stroke::new(1.5, c.gamma_multiply(0.8)),
                    );
                    for k in 0..2 {
                        if let Some(q) = proj.point(&pred[2 * beam + k]) {
                            painter.circle_stroke(q, 6.0, Stroke::new(1.5, c));
                            drawn.predicted_spots += 1;
                        }
                    }
                }
            }
        }
        if let Some(sp) = spots {
            for s in &sp.spots {
                let beam = usize::from(s.name.starts_with('B'));
                if let Some(q) = proj.point(&V3::from(s.position_mm)) {
                    painter.circle_filled(q, 3.5, BEAM_COLOURS[beam]);
                    painter.text(
                        q + Vec2::new(6.0, -6.0),
                        egui::Align2::LEFT_BOTTOM,
                        &s.name,
                        egui::FontId::proportional(11.0),
                        BEAM_COLOURS[beam],
                    );
                    drawn.measured_spots += 1;
                }
            }
        }
        painter.text(
            rect.left_top() + Vec2::new(6.0, 4.0),
            egui::Align2::LEFT_TOP,
            "3D: drag orbit, right-drag pan, wheel zoom, double-click reset  \
             (filled: measured spots, rings: the pose's)",
            egui::FontId::proportional(11.0),
            Color32::from_gray(160),
        );
        drawn
    }
}
