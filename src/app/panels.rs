//! The panels around the viewport: menu bar, status bar, training (stats, plots, controls) and
//! cameras (snap to a view, render and camera modes). They draw and return what the user asked
//! for as `Action`s; the app applies them.

use eframe::egui;
use egui_plot::{Corner, Legend, Line, Plot, Points};

use super::training_thread::{Command, RunState};
use super::viewer::CameraMode;
use super::window::{AppOptions, Pick, Session, ViewRef, ViewerApp};
use crate::cli::render::Mode;

pub enum Action {
    Pick(Pick),
    /// A scene, run or PLY, told apart by `app::classify`.
    OpenPath(std::path::PathBuf),
    Command(Command),
    Quit,
}

/// Plots draw at most this many points per line (the history keeps every step).
const PLOT_POINTS: usize = 1500;

pub fn menu_bar(ui: &mut egui::Ui, app: &mut ViewerApp) -> Option<Action> {
    let mut action = None;
    let training = app.session.as_ref().is_some_and(|s| s.source.trains() && !matches!(s.state, RunState::Loading | RunState::Failed));
    let has_model = app.session.as_ref().is_some_and(|s| s.snapshot.is_some());
    egui::Panel::top("menu").show(ui, |ui| {
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button("File", |ui| {
                if ui.button("Open scene folder…").clicked() {
                    action = Some(Action::Pick(Pick::OpenScene));
                }
                if ui.button("Open run folder…").clicked() {
                    action = Some(Action::Pick(Pick::OpenRun));
                }
                if ui.button("Open PLY…").clicked() {
                    action = Some(Action::Pick(Pick::OpenPly));
                }
                ui.menu_button("Recent", |ui| {
                    if app.recent.entries.is_empty() {
                        ui.label("(none)");
                    }
                    for path in app.recent.entries.clone() {
                        if ui.button(path.display().to_string()).clicked() {
                            action = Some(Action::OpenPath(path));
                        }
                    }
                });
                ui.separator();
                if ui.add_enabled(training, egui::Button::new("Save run (checkpoint + PLY)…")).clicked() {
                    action = Some(Action::Pick(Pick::SaveRun));
                }
                if ui.add_enabled(has_model, egui::Button::new("Export PLY…")).clicked() {
                    action = Some(Action::Pick(Pick::ExportPly));
                }
                ui.separator();
                if ui.button("Quit").clicked() {
                    action = Some(Action::Quit);
                }
            });
            ui.menu_button("View", |ui| {
                mode_choice(ui, &mut app.options.mode);
                ui.separator();
                if let Some(session) = app.session.as_mut() {
                    if let Some(cam) = session.camera.as_mut() {
                        ui.radio_value(&mut cam.mode, CameraMode::Orbit, "Orbit camera");
                        ui.radio_value(&mut cam.mode, CameraMode::Fly, "Fly camera (WASD)");
                    }
                    if ui.button("Reset view (R)").clicked() {
                        session.reset_view();
                    }
                }
            });
            ui.menu_button("Help", |ui| {
                ui.label(
                    "Viewport: left drag orbits (fly mode: looks around), right or middle drag or \
                     shift + left drag pans, the wheel zooms, WASD moves, Q / E down / up, shift is \
                     faster, R resets the view.\n\nHeadless: `unilift train`, `unilift render`, \
                     `unilift demo`, `unilift screenshot`.",
                );
            });
        });
    });
    action
}

fn mode_choice(ui: &mut egui::Ui, mode: &mut Mode) {
    ui.radio_value(mode, Mode::Rgb, "RGB");
    ui.radio_value(mode, Mode::Depth, "Depth");
    ui.radio_value(mode, Mode::Alpha, "Alpha");
}

pub fn status_bar(ui: &mut egui::Ui, app: &ViewerApp) {
    egui::Panel::bottom("status").show(ui, |ui| {
        ui.horizontal(|ui| {
            let (text, is_error) = &app.status;
            if *is_error {
                ui.colored_label(ui.visuals().error_fg_color, text);
            } else {
                ui.label(text);
            }
            ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                if let Some(info) = app.viewport_info().filter(|i| i.frames > 0) {
                    ui.label(format!("viewport {}×{} · {:.0} ms ({:.1} fps)", info.width, info.height, info.frame_ms, 1e3 / info.frame_ms.max(1e-3)));
                }
            });
        });
    });
}

fn state_text(state: RunState) -> &'static str {
    match state {
        RunState::Loading => "loading",
        RunState::Ready => "ready",
        RunState::Running => "training",
        RunState::Paused => "paused",
        RunState::Finished => "finished",
        RunState::Stopped => "stopped",
        RunState::ViewOnly => "viewing a model",
        RunState::Failed => "failed",
    }
}

/// Every `n`-th point so that at most `PLOT_POINTS` remain (the last one always).
fn decimate(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let step = points.len().div_ceil(PLOT_POINTS).max(1);
    let mut out: Vec<[f64; 2]> = points.iter().step_by(step).copied().collect();
    if let Some(last) = points.last() {
        if out.last() != Some(last) {
            out.push(*last);
        }
    }
    out
}

pub fn training_panel(ui: &mut egui::Ui, session: &mut Session) -> Vec<Action> {
    let mut actions = Vec::new();
    egui::Panel::left("training").default_size(270.0).show(ui, |ui| {
        egui::ScrollArea::vertical().show(ui, |ui| {
            let name = session.loaded.as_ref().map(|l| l.name.clone()).unwrap_or_else(|| session.source.path().display().to_string());
            ui.heading(name);
            ui.label(format!("state: {}", state_text(session.state)));
            if !session.source.trains() {
                if let Some(s) = &session.snapshot {
                    ui.label(format!("{} Gaussians", s.params.count));
                }
                return;
            }
            let it = session.iteration();
            let total = session.target_iterations.max(1);
            ui.add(egui::ProgressBar::new(it as f32 / total as f32).text(format!("iteration {it} / {total}")));
            ui.horizontal(|ui| {
                ui.label("iterations");
                // No lower bound at the current iteration: a range that moves with training would
                // clamp (and so "change") the value every frame. The thread clamps instead.
                let mut target = session.target_iterations;
                let r = ui.add(egui::DragValue::new(&mut target).range(1..=10_000_000).speed(50));
                if r.changed() && target != session.target_iterations {
                    session.set_iterations(target);
                }
            });
            egui::Grid::new("stats").num_columns(2).show(ui, |ui| {
                let stats = session.stats.unwrap_or_default();
                let row = |ui: &mut egui::Ui, k: &str, v: String| {
                    ui.label(k);
                    ui.label(v);
                    ui.end_row();
                };
                row(ui, "it/s", format!("{:.2}", stats.iterations_per_second));
                let gaussians = session.snapshot.as_ref().map(|s| s.params.count).unwrap_or(0).max(stats.num_gaussians);
                row(ui, "Gaussians", gaussians.to_string());
                row(ui, "loss", format!("{:.4}", stats.loss));
                row(ui, "train PSNR", format!("{:.2} dB", stats.psnr));
                let test = session.last_eval.map(|(i, m)| format!("{:.2} dB (it {i})", m.psnr)).unwrap_or_else(|| "–".into());
                row(ui, "test PSNR", test);
            });
            ui.horizontal_wrapped(|ui| {
                let state = session.state;
                if ui.add_enabled(state == RunState::Ready, egui::Button::new("Start")).clicked() {
                    actions.push(Action::Command(Command::Start));
                }
                if state == RunState::Running {
                    if ui.button("Pause").clicked() {
                        actions.push(Action::Command(Command::Pause));
                    }
                } else if ui.add_enabled(state == RunState::Paused, egui::Button::new("Resume")).clicked() {
                    actions.push(Action::Command(Command::Resume));
                }
                let stoppable = matches!(state, RunState::Ready | RunState::Running | RunState::Paused);
                if ui.add_enabled(stoppable, egui::Button::new("Stop")).clicked() {
                    actions.push(Action::Command(Command::Stop));
                }
                let saveable = !matches!(state, RunState::Loading | RunState::Failed);
                if ui.add_enabled(saveable, egui::Button::new("Save…")).clicked() {
                    actions.push(Action::Pick(Pick::SaveRun));
                }
            });
            ui.separator();
            ui.label("loss");
            Plot::new("loss").height(140.0).allow_scroll(false).show(ui, |p| {
                p.line(Line::new("loss", decimate(&session.loss_history)));
            });
            ui.label("PSNR (dB)");
            Plot::new("psnr").height(140.0).allow_scroll(false).legend(Legend::default().position(Corner::RightBottom)).show(ui, |p| {
                p.line(Line::new("train view", decimate(&session.psnr_history)));
                if !session.test_psnr.is_empty() {
                    p.line(Line::new("test views", session.test_psnr.clone()));
                    p.points(Points::new("test views", session.test_psnr.clone()).radius(3.0));
                }
            });
        });
    });
    actions
}

pub fn camera_panel(ui: &mut egui::Ui, session: &mut Session, options: &mut AppOptions) {
    egui::Panel::right("cameras").default_size(230.0).show(ui, |ui| {
        ui.heading("View");
        ui.horizontal(|ui| mode_choice(ui, &mut options.mode));
        if let Some(cam) = session.camera.as_mut() {
            ui.horizontal(|ui| {
                ui.radio_value(&mut cam.mode, CameraMode::Orbit, "orbit");
                ui.radio_value(&mut cam.mode, CameraMode::Fly, "fly");
            });
        }
        ui.horizontal(|ui| {
            ui.label("resolution");
            egui::ComboBox::from_id_salt("max side").selected_text(format!("{} px", options.max_side)).show_ui(ui, |ui| {
                for side in [256, 512, 768, 1024, 2048] {
                    ui.selectable_value(&mut options.max_side, side, format!("{side} px"));
                }
            });
        });
        if ui.button("Reset view").clicked() {
            session.reset_view();
        }
        ui.separator();
        ui.heading("Cameras");
        let (n_train, n_test) = (session.views(false).len(), session.views(true).len());
        if n_train + n_test == 0 {
            ui.label("this model comes without cameras");
            return;
        }
        ui.horizontal(|ui| {
            let mut sel = session.selected;
            if ui.add_enabled(n_train > 0, egui::RadioButton::new(!sel.test, format!("train ({n_train})"))).clicked() {
                sel = ViewRef { test: false, index: 0 };
            }
            if ui.add_enabled(n_test > 0, egui::RadioButton::new(sel.test, format!("test ({n_test})"))).clicked() {
                sel = ViewRef { test: true, index: 0 };
            }
            if sel != session.selected {
                session.snap_to(sel);
            }
        });
        let count = session.views(session.selected.test).len();
        if count > 0 {
            let mut index = session.selected.index.min(count - 1);
            if ui.add(egui::Slider::new(&mut index, 0..=count - 1).text("view")).changed() {
                session.snap_to(ViewRef { test: session.selected.test, index });
            }
        }
        ui.horizontal(|ui| {
            let snapped = session.snapped.is_some();
            if ui.add_enabled(!snapped, egui::Button::new("Snap to camera")).clicked() {
                session.snap_to(session.selected);
            }
            if ui.add_enabled(snapped, egui::Button::new("Free camera")).clicked() {
                session.unsnap();
            }
        });
        ui.separator();
        egui::ScrollArea::vertical().show(ui, |ui| {
            let test = session.selected.test;
            let stems: Vec<String> = session.views(test).iter().map(|v| v.stem.clone()).collect();
            for (index, stem) in stems.into_iter().enumerate() {
                let r = ViewRef { test, index };
                if ui.selectable_label(session.snapped == Some(r), stem).clicked() {
                    session.snap_to(r);
                }
            }
        });
    });
}

#[cfg(test)]
mod tests {
    use super::decimate;

    #[test]
    fn decimation_bounds_the_points_and_keeps_the_ends() {
        let pts: Vec<[f64; 2]> = (0..10_007).map(|i| [i as f64, 0.0]).collect();
        let d = decimate(&pts);
        assert!(d.len() <= super::PLOT_POINTS + 1);
        assert_eq!(d.first(), pts.first());
        assert_eq!(d.last(), pts.last());
        assert_eq!(decimate(&[]), Vec::<[f64; 2]>::new());
    }
}
