//! The one timeline that drives every view: a time, a span, play and pause at a speed, stepping
//! frame by frame.
//!
//! Keys: space plays or pauses, left and right step one frame, shift+left and shift+right one
//! second, page up and page down ten seconds, home and end go to the ends, `+` and `-` double
//! and halve the speed.

use egui::{Key, Ui};

/// Playback speeds offered.
pub const SPEEDS: [f64; 9] = [0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 60.0];

/// The timeline's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Timeline {
    /// Current time (s from the epoch).
    pub t: f64,
    /// First and last time (s).
    pub span: (f64, f64),
    /// Whether it is playing.
    pub playing: bool,
    /// Playback speed (times real time).
    pub speed: f64,
}

impl Default for Timeline {
    fn default() -> Self {
        Timeline {
            t: 0.0,
            span: (0.0, 0.0),
            playing: false,
            speed: 1.0,
        }
    }
}

impl Timeline {
    /// Sets the time, clamped to the span.
    pub fn set(&mut self, t: f64) {
        self.t = t.clamp(self.span.0, self.span.1.max(self.span.0));
    }

    /// The time of the frame `dir` frames away from the current one (`frames` sorted), or the
    /// current time moved by 5 ms per frame without frames.
    pub fn step(&mut self, frames: Option<&[f64]>, dir: i64) {
        match frames.filter(|f| !f.is_empty()) {
            Some(f) => {
                // The frame shown is the last at or before t.
                let cur = f.partition_point(|&x| x <= self.t + 1e-9).saturating_sub(1) as i64;
                let i = (cur + dir).clamp(0, f.len() as i64 - 1) as usize;
                self.set(f[i]);
            }
            None => self.set(self.t + 0.005 * dir as f64),
        }
    }

    /// Advances a playing timeline by `dt` seconds of wall time; stops at the end.
    pub fn advance(&mut self, dt: f64) {
        if !self.playing {
            return;
        }
        self.set(self.t + dt * self.speed);
        if self.t >= self.span.1 {
            self.playing = false;
        }
    }

    fn faster(&mut self, up: bool) {
        let i = SPEEDS
            .iter()
            .position(|&s| s >= self.speed - 1e-12)
            .unwrap_or(SPEEDS.len() - 1);
        let j = if up {
            (i + 1).min(SPEEDS.len() - 1)
        } else {
            i.saturating_sub(1)
        };
        self.speed = SPEEDS[j];
    }

    /// Applies the keyboard shortcuts (unless a text field has focus).
    pub fn keys(&mut self, ui: &Ui, frames: Option<&[f64]>) {
        if ui.ctx().egui_wants_keyboard_input() {
            return;
        }
        let (space, left, right, shift, pgup, pgdn, home, end, plus, minus) = ui.input(|i| {
            (
                i.key_pressed(Key::Space),
                i.key_pressed(Key::ArrowLeft),
                i.key_pressed(Key::ArrowRight),
                i.modifiers.shift,
                i.key_pressed(Key::PageUp),
                i.key_pressed(Key::PageDown),
                i.key_pressed(Key::Home),
                i.key_pressed(Key::End),
                i.key_pressed(Key::Plus) || i.key_pressed(Key::Equals),
                i.key_pressed(Key::Minus),
            )
        });
        if space {
            if !self.playing && self.t >= self.span.1 {
                self.t = self.span.0;
            }
            self.playing = !self.playing;
        }
        for (pressed, dir) in [(left, -1), (right, 1)] {
            if pressed {
                self.playing = false;
                if shift {
                    self.set(self.t + dir as f64);
                } else {
                    self.step(frames, dir);
                }
            }
        }
        if pgup {
            self.set(self.t - 10.0);
        }
        if pgdn {
            self.set(self.t + 10.0);
        }
        if home {
            self.set(self.span.0);
        }
        if end {
            self.set(self.span.1);
        }
        if plus {
            self.faster(true);
        }
        if minus {
            self.faster(false);
        }
    }

    /// Draws the controls: play/pause, step buttons, the slider, the speed.
    pub fn ui(&mut self, ui: &mut Ui, frames: Option<&[f64]>) {
        ui.horizontal(|ui| {
            if ui.button("|<").on_hover_text("Start (Home)").clicked() {
                self.set(self.span.0);
            }
            if ui
                .button("<")
                .on_hover_text("Previous frame (Left)")
                .clicked()
            {
                self.playing = false;
                self.step(frames, -1);
            }
            let label = if self.playing { "Pause" } else { "Play" };
            if ui
                .button(label)
                .on_hover_text("Play or pause (Space)")
                .clicked()
            {
                if !self.playing && self.t >= self.span.1 {
                    self.t = self.span.0;
                }
                self.playing = !self.playing;
            }
            if ui.button(">").on_hover_text("Next frame (Right)").clicked() {
                self.playing = false;
                self.step(frames, 1);
            }
            if ui.button(">|").on_hover_text("End (End)").clicked() {
                self.set(self.span.1);
            }
            egui::ComboBox::from_id_salt("speed")
                .selected_text(format!("{}x", self.speed))
                .width(60.0)
                .show_ui(ui, |ui| {
                    for s in SPEEDS {
                        ui.selectable_value(&mut self.speed, s, format!("{s}x"));
                    }
                })
                .response
                .on_hover_text("Playback speed (+ / -)");
            let label = ui.label(format!("t = {:.3} s", self.t));
            ui.spacing_mut().slider_width = (ui.available_width() - 16.0).max(100.0);
            let (a, b) = self.span;
            let mut t = self.t;
            let slider = egui::Slider::new(&mut t, a..=b.max(a))
                .show_value(false)
                .clamping(egui::SliderClamping::Always);
            if ui.add(slider).labelled_by(label.id).changed() {
                self.playing = false;
                self.set(t);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tl() -> Timeline {
        Timeline {
            span: (0.0, 10.0),
            ..Timeline::default()
        }
    }

    #[test]
    fn steps_go_frame_to_frame_and_stop_at_the_ends() {
        let frames = [0.0, 0.005, 0.010, 0.020];
        let mut t = tl();
        t.step(Some(&frames), 1);
        assert_eq!(t.t, 0.005);
        t.step(Some(&frames), 2);
        assert_eq!(t.t, 0.020);
        t.step(Some(&frames), 1);
        assert_eq!(t.t, 0.020);
        t.step(Some(&frames), -10);
        assert_eq!(t.t, 0.0);
        // Between frames, back goes to the frame shown (the one before).
        t.set(0.012);
        t.step(Some(&frames), -1);
        assert_eq!(t.t, 0.005);
    }

    #[test]
    fn playing_advances_at_speed_and_stops_at_the_end() {
        let mut t = tl();
        t.playing = true;
        t.speed = 2.0;
        t.advance(1.5);
        assert_eq!(t.t, 3.0);
        t.advance(10.0);
        assert_eq!(t.t, 10.0);
        assert!(!t.playing);
    }

    #[test]
    fn speed_steps_through_the_list() {
        let mut t = tl();
        t.faster(true);
        assert_eq!(t.speed, 2.0);
        t.faster(false);
        t.faster(false);
        assert_eq!(t.speed, 0.5);
    }
}
