//! The panels around the viewport: menu bar, status bar, training (stats, plots, controls) and
//! cameras (snap to a view, render and camera modes). They draw and return what the user asked
//! for as `Action`s; the app applies them.

use eframe::egui;
use egui_plot::{Corner, Legend, Line, Plot, Points};

use super::training_thread::{Command, RunState};
use super::viewer::CameraMode;
use super::editor::ClickMode;
use super::window::{AppOptions, EditAction, ExportKind, Pick, Session, SideTab, ViewRef, ViewerApp};
use crate::cli::render::Mode;

pub enum Action {
    Pick(Pick),
    /// A scene, run or PLY, told apart by `app::classify`.
    OpenPath(std::path::PathBuf),
    Command(Command),
    Edit(EditAction),
    Quit,
}

/// Plots draw at most this many points per line (the history keeps every step).
const PLOT_POINTS: usize = 1500;

/// The window's clear colour: the panels' fill, so that panels can leave their fill out.
pub fn clear_color(visuals: &egui::Visuals) -> [f32; 4] {
    visuals.panel_fill.to_normalized_gamma_f32()
}

/// A side/top/bottom panel's frame without its fill (the window is cleared to that colour
/// already). A software renderer shades every pixel of a fill, so the window's fills cost as much
/// to paint as everything else in an idle frame.
pub fn unfilled_panel(ui: &egui::Ui) -> egui::Frame {
    egui::Frame::side_top_panel(ui.style()).fill(egui::Color32::TRANSPARENT)
}

/// The central panel's frame without its fill (see `unfilled_panel`).
pub fn unfilled_central_panel(ui: &egui::Ui) -> egui::Frame {
    egui::Frame::central_panel(ui.style()).fill(egui::Color32::TRANSPARENT)
}

pub fn menu_bar(ui: &mut egui::Ui, app: &mut ViewerApp) -> Option<Action> {
    let mut action = None;
    let training = app.session.as_ref().is_some_and(|s| s.trains() && !matches!(s.state, RunState::Loading | RunState::Failed));
    let has_model = app.session.as_ref().is_some_and(|s| s.snapshot.is_some());
    egui::Panel::top("menu").frame(unfilled_panel(ui)).show(ui, |ui| {
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button("File", |ui| {
                if ui.button("Open scene folder…").clicked() {
                    action = Some(Action::Pick(Pick::OpenScene));
                }
                if ui.button("Open run folder…").clicked() {
                    action = Some(Action::Pick(Pick::OpenRun));
                }
                if ui.button("Open model (PLY, SPZ, .splat, SOG)…").clicked() {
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
                let editing = app.session.as_ref().is_some_and(|s| s.editor.is_some());
                let selected = app.session.as_ref().and_then(|s| s.editor.as_ref()).is_some_and(|e| !e.selection.is_empty());
                if ui.add_enabled(has_model, egui::Button::new("Export scene PLY (features + ids)…")).clicked() {
                    action = Some(Action::Pick(Pick::ExportPly));
                }
                if ui.add_enabled(selected, egui::Button::new("Export selection PLY…")).clicked() {
                    action = Some(Action::Pick(Pick::Export(ExportKind::Selection)));
                }
                if ui.add_enabled(editing, egui::Button::new("Export clean PLY (standard 3DGS only)…")).clicked() {
                    action = Some(Action::Pick(Pick::Export(ExportKind::Clean)));
                }
                if ui.add_enabled(has_model, egui::Button::new("Export SPZ / SOG / .splat (web viewers)…")).clicked() {
                    action = Some(Action::Pick(Pick::Export(ExportKind::Compact)));
                }
                ui.separator();
                if ui.button("Quit").clicked() {
                    action = Some(Action::Quit);
                }
            });
            ui.menu_button("Edit", |ui| {
                let editor = app.session.as_ref().and_then(|s| s.editor.as_ref());
                let (undo, redo) = editor.map(|e| (e.can_undo(), e.can_redo())).unwrap_or((false, false));
                for (enabled, label, a) in [
                    (undo, "Undo (Ctrl+Z)", EditAction::Undo),
                    (redo, "Redo (Ctrl+Shift+Z)", EditAction::Redo),
                    (true, "Select all", EditAction::SelectAll),
                    (true, "Select none", EditAction::SelectNone),
                    (true, "Invert selection", EditAction::Invert),
                    (true, "Drop the selection's strays", EditAction::DropStrays),
                    (true, "Delete selection (Del)", EditAction::Delete),
                    (true, "Isolate selection", EditAction::Isolate),
                    (true, "Copy (Ctrl+C)", EditAction::Copy),
                    (true, "Paste moved by the gizmo (Ctrl+V)", EditAction::Paste),
                    (true, "Place selection on surface", EditAction::PlaceOnSurface),
                ] {
                    if ui.add_enabled(enabled, egui::Button::new(label)).clicked() {
                        action = Some(Action::Edit(a));
                    }
                }
            });
            ui.menu_button("View", |ui| {
                mode_choice(ui, &mut app.options.mode);
                ui.separator();
                if let Some(session) = app.session.as_mut() {
                    // The mask level the ids, PCA, uncertainty and clicks use.
                    let levels = session.levels();
                    for l in &levels {
                        ui.radio_value(&mut session.level, *l, format!("{} level", crate::edit::level_name(*l)));
                    }
                    if !levels.is_empty() {
                        ui.separator();
                    }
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
    ui.radio_value(mode, Mode::Ids, "Ids");
    ui.radio_value(mode, Mode::Pca, "PCA");
    ui.radio_value(mode, Mode::Uncertainty, "Uncertainty");
}

fn swatch(ui: &mut egui::Ui, id: u32) {
    let [r, g, b] = crate::cli::render::palette(id);
    let (rect, _) = ui.allocate_exact_size(egui::vec2(12.0, 12.0), egui::Sense::hover());
    ui.painter().rect_filled(rect, 2.0, egui::Color32::from_rgb(r, g, b));
}

/// Selection, edits and the object list.
fn edit_contents(ui: &mut egui::Ui, session: &mut Session, options: &mut AppOptions) -> Vec<EditAction> {
    let mut actions = Vec::new();
    let levels = session.levels();
    let running = session.state == RunState::Running;
    {
        egui::ScrollArea::vertical().id_salt("edit scroll").show(ui, |ui| {
            ui.horizontal_wrapped(|ui| mode_choice(ui, &mut options.mode));
            ui.heading("Select & edit");
            if running {
                ui.label("Clicking or editing pauses training; resuming trains on the edited model.");
            }
            if !levels.is_empty() {
                ui.horizontal(|ui| {
                    ui.label("level");
                    for l in &levels {
                        ui.radio_value(&mut session.level, *l, crate::edit::level_name(*l));
                    }
                });
            } else {
                ui.label("this model has no instance features: click-select needs a model trained with masks");
            }
            let level = session.level;
            let Some(editor) = session.editor.as_mut() else {
                if let Some(label) = session.busy_with() {
                    ui.horizontal(|ui| {
                        ui.spinner();
                        ui.label(format!("{label}…"));
                    });
                } else if !running {
                    ui.label("waiting for the model…");
                }
                return;
            };
            editor.set_level(level);
            ui.label(format!("{} of {} Gaussians selected", editor.selection.len(), editor.cloud().len()));
            ui.label("click: select object · shift: add · ctrl: remove");
            ui.horizontal_wrapped(|ui| {
                for (label, a) in [("All", EditAction::SelectAll), ("None", EditAction::SelectNone), ("Invert", EditAction::Invert)] {
                    if ui.button(label).clicked() {
                        actions.push(a);
                    }
                }
                let hint = "leave out the selected Gaussians apart from the selection's main parts (a segmentation gives some Gaussians elsewhere an object's id)";
                if ui.button("Drop strays").on_hover_text(hint).clicked() {
                    actions.push(EditAction::DropStrays);
                }
            });
            ui.horizontal(|ui| {
                ui.add(egui::Slider::new(&mut editor.similarity, 0.0..=1.0).text("similar"));
                if ui.button("Grow").on_hover_text("add Gaussians whose feature is this similar (cosine) to the selection's mean").clicked() {
                    actions.push(EditAction::GrowSimilar);
                }
            });
            let mut highlight = editor.highlight;
            if ui.checkbox(&mut highlight, "highlight selection").changed() {
                editor.set_highlight(highlight);
            }
            ui.separator();
            ui.horizontal_wrapped(|ui| {
                if ui.add_enabled(editor.can_undo(), egui::Button::new("Undo")).clicked() {
                    actions.push(EditAction::Undo);
                }
                if ui.add_enabled(editor.can_redo(), egui::Button::new("Redo")).clicked() {
                    actions.push(EditAction::Redo);
                }
                for (label, a) in [("Delete", EditAction::Delete), ("Isolate", EditAction::Isolate), ("Copy", EditAction::Copy), ("Place on surface", EditAction::PlaceOnSurface)] {
                    if ui.button(label).clicked() {
                        actions.push(a);
                    }
                }
            });
            ui.horizontal(|ui| {
                egui::color_picker::color_edit_button_rgb(ui, &mut editor.recolour_rgb);
                if ui.button("Recolour").on_hover_text("give the selection this colour, keeping its shading").clicked() {
                    actions.push(EditAction::Recolour);
                }
            });
            ui.label("gizmo (about the selection's centre; in the viewport drag the x / y / z arrows to move, the rings to rotate, the outer circle to scale)");
            egui::Grid::new("gizmo").num_columns(4).show(ui, |ui| {
                ui.label("move");
                for v in editor.gizmo.translation.iter_mut() {
                    ui.add(egui::DragValue::new(v).speed(0.01).max_decimals(3));
                }
                ui.end_row();
                ui.label("rotate °");
                for v in editor.gizmo.rotation_deg.iter_mut() {
                    ui.add(egui::DragValue::new(v).speed(1.0).range(-360.0..=360.0));
                }
                ui.end_row();
                ui.label("scale");
                ui.add(egui::DragValue::new(&mut editor.gizmo.scale).speed(0.01).range(0.01..=100.0));
                ui.end_row();
            });
            // Wrapped: "Paste copy (N copied)" would push the row past the fixed-width panel.
            ui.horizontal_wrapped(|ui| {
                let paste = match editor.copied() {
                    Some(n) => format!("Paste copy ({n} copied)"),
                    None => "Paste copy".to_string(),
                };
                if ui.button(paste).on_hover_text("a copy of the copied Gaussians (or, with nothing copied, of the selection), moved by the gizmo").clicked() {
                    actions.push(EditAction::Paste);
                }
                if ui.button("Move selection").clicked() {
                    actions.push(EditAction::Transform);
                }
                if ui.button("Reset").clicked() {
                    editor.gizmo = Default::default();
                }
            });
            ui.separator();
            ui.heading("Objects");
            let rows = editor.objects();
            if rows.is_empty() {
                ui.label("no instance ids at this level");
            }
            egui::Grid::new("objects").num_columns(4).striped(true).show(ui, |ui| {
                for row in rows {
                    let mut visible = !row.hidden;
                    if ui.checkbox(&mut visible, "").on_hover_text("visible").changed() {
                        editor.set_hidden(row.id, !visible);
                    }
                    swatch(ui, row.id);
                    let key = (editor.level, row.id);
                    let mut name = editor.name(row.id);
                    // A fixed width: the grid would otherwise shrink the field to a few letters.
                    if ui.add_sized([110.0, 18.0], egui::TextEdit::singleline(&mut name)).changed() {
                        editor.names.insert(key, name);
                    }
                    // Short enough for the fixed-width panel: "selected/count" when partly selected.
                    let text = if row.selected > 0 && row.selected < row.count { format!("{}/{}", row.selected, row.count) } else { row.count.to_string() };
                    if ui.selectable_label(row.selected == row.count, text).on_hover_text(format!("id {}: {} Gaussians, {} selected; click selects, shift adds, ctrl removes", row.id, row.count, row.selected)).clicked() {
                        let m = ui.input(|i| i.modifiers);
                        let mode = if m.shift { ClickMode::Add } else if m.command || m.ctrl { ClickMode::Remove } else { ClickMode::Replace };
                        actions.push(EditAction::SelectObject(row.id, mode));
                    }
                    ui.end_row();
                }
            });
        });
    }
    actions
}

pub fn status_bar(ui: &mut egui::Ui, app: &ViewerApp) {
    egui::Panel::bottom("status").frame(unfilled_panel(ui)).show(ui, |ui| {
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

/// A training plot without the filled background. A software renderer (lavapipe) blends every
/// pixel of a fill at each repaint, and the two plots' backgrounds cost about 5 ms of a
/// 20 ms window paint there, where every new viewport frame means a repaint.
fn plot(id: &str) -> Plot<'_> {
    Plot::new(id).height(140.0).allow_scroll(false).show_background(false)
}

/// The frame the plot's background would have drawn, as a stroke only.
fn outline(ui: &egui::Ui, rect: egui::Rect) {
    ui.painter().rect_stroke(rect, 0.0, ui.visuals().widgets.noninteractive.bg_stroke, egui::StrokeKind::Inside);
}

pub fn training_panel(ui: &mut egui::Ui, session: &mut Session) -> Vec<Action> {
    let mut actions = Vec::new();
    egui::Panel::left("training").default_size(270.0).frame(unfilled_panel(ui)).show(ui, |ui| {
        egui::ScrollArea::vertical().show(ui, |ui| {
            let name = session.loaded.as_ref().map(|l| l.name.clone()).unwrap_or_else(|| session.source.path().display().to_string());
            ui.heading(name);
            ui.label(format!("state: {}", state_text(session.state)));
            if !session.trains() {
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
                // Typed digits apply when the field is left (Enter): "1000" must not pass through
                // "1", which would end the run at the current iteration.
                let r = ui.add(egui::DragValue::new(&mut target).range(1..=10_000_000).speed(50).update_while_editing(false));
                if r.changed() && target != session.target_iterations {
                    session.set_iterations(target);
                }
            });
            egui::Grid::new("stats").num_columns(2).show(ui, |ui| {
                let row = |ui: &mut egui::Ui, k: &str, v: String| {
                    ui.label(k);
                    ui.label(v);
                    ui.end_row();
                };
                // Before the first step of this session (a reopened run) there is nothing to show.
                let measured = |f: &dyn Fn(&super::training_thread::Stats) -> String| session.stats.as_ref().map_or_else(|| "–".to_string(), f);
                let rate = if session.yielding { "waiting while the camera moves".to_string() } else { measured(&|s| format!("{:.2}", s.iterations_per_second)) };
                row(ui, "it/s", rate);
                let stats = session.stats.unwrap_or_default();
                let gaussians = session.snapshot.as_ref().map(|s| s.params.count).unwrap_or(0).max(stats.num_gaussians);
                // Edits not yet handed to training change the count the next step trains.
                let edited = session.editor.as_ref().filter(|e| e.has_edits()).map(|e| e.cloud().len()).filter(|&n| n != gaussians);
                row(ui, "Gaussians", edited.map_or(gaussians.to_string(), |n| format!("{gaussians} ({n} edited)")));
                row(ui, "loss", measured(&|s| format!("{:.4}", s.loss)));
                row(ui, "train PSNR", measured(&|s| format!("{:.2} dB", s.psnr)));
                // The last evaluation (also a reopened run's last one, from its history).
                let test = session.test_psnr.last().map(|p| format!("{:.2} dB (it {})", p[1], p[0])).unwrap_or_else(|| "–".into());
                row(ui, "test PSNR", test);
                if stats.gpu_memory > 0 {
                    row(ui, "GPU memory", crate::gpu::context::format_memory(stats.gpu_memory));
                }
            });
            let levels = session.levels();
            if let (false, super::training_thread::Source::Scene { config, .. }) = (levels.is_empty(), &session.source) {
                let pixels = if config.codebook_pixels == 0 { "all pixels".to_string() } else { format!("{} sampled pixels", config.codebook_pixels) };
                ui.label(format!("segmentation: {} level(s), codebook terms on {pixels} per view", levels.len()))
                    .on_hover_text("the viewer samples pixels so training stays interactive on slow GPUs; `unilift train` uses all (--codebook-pixels)");
            }
            ui.horizontal_wrapped(|ui| {
                let state = session.state;
                if ui.add_enabled(state == RunState::Ready, egui::Button::new("Start")).clicked() {
                    actions.push(Action::Command(Command::Start));
                }
                if state == RunState::Running {
                    if ui.button("Pause").clicked() {
                        actions.push(Action::Command(Command::Pause));
                    }
                } else if ui
                    .add_enabled(state == RunState::Paused, egui::Button::new(if session.editor.as_ref().is_some_and(|e| e.has_edits()) { "Resume with the edits" } else { "Resume" }))
                    .clicked()
                {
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
            let loss = plot("loss").show(ui, |p| {
                p.line(Line::new("loss", decimate(&session.loss_history)));
            });
            outline(ui, loss.response.rect);
            ui.label("PSNR (dB)");
            let psnr = plot("psnr").legend(Legend::default().position(Corner::RightBottom)).show(ui, |p| {
                p.line(Line::new("train view", decimate(&session.psnr_history)));
                if !session.test_psnr.is_empty() {
                    p.line(Line::new("test views", session.test_psnr.clone()));
                    p.points(Points::new("test views", session.test_psnr.clone()).radius(3.0));
                }
            });
            outline(ui, psnr.response.rect);
        });
    });
    actions
}

/// The right side: view and cameras, or selection and editing (one panel, so the viewport
/// keeps its width).
pub fn side_panel(ui: &mut egui::Ui, session: &mut Session, options: &mut AppOptions) -> Vec<EditAction> {
    let mut actions = Vec::new();
    // A fixed width: the viewport must not change size (and re-render) as the selection or the
    // tab changes the panel's content.
    // Wider content scrolls instead of widening the panel.
    egui::Panel::right("cameras").exact_size(285.0).resizable(false).frame(unfilled_panel(ui)).show(ui, |ui| {
        egui::ScrollArea::both().auto_shrink([false, false]).show(ui, |ui| {
            ui.horizontal(|ui| {
                ui.selectable_value(&mut session.side_tab, SideTab::View, "View & cameras");
                let selected = session.editor.as_ref().map(|e| e.selection.len()).unwrap_or(0);
                let label = if selected > 0 { format!("Edit ({selected} sel.)") } else { "Edit".to_string() };
                ui.selectable_value(&mut session.side_tab, SideTab::Edit, label);
            });
            ui.separator();
            match session.side_tab {
                SideTab::View => camera_contents(ui, session, options),
                SideTab::Edit => actions = edit_contents(ui, session, options),
            }
        });
    });
    actions
}

fn camera_contents(ui: &mut egui::Ui, session: &mut Session, options: &mut AppOptions) {
    {
        ui.heading("View");
        ui.horizontal_wrapped(|ui| mode_choice(ui, &mut options.mode));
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
        ui.checkbox(&mut options.yield_training, "smooth navigation").on_hover_text(
            "while the camera moves, training waits if this GPU cannot render a frame and take a training step within 100 ms",
        );
        if ui.button("Reset view").clicked() {
            session.reset_view();
        }
        ui.separator();
        ui.heading("Cameras");
        let (n_train, n_test) = (session.views(false).len(), session.views(true).len());
        if n_train + n_test == 0 {
            ui.label(match session.state {
                RunState::Failed => "nothing opened, so no cameras (see the error)",
                RunState::Loading => "loading…",
                _ => "this model comes without cameras",
            });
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
        let has_masks = session.view(session.selected).is_some_and(|v| !v.masks.is_empty());
        ui.add_enabled(has_masks, egui::Checkbox::new(&mut session.beside_masks, "masks beside the render (not the photo)"))
            .on_disabled_hover_text("this view has no instance masks");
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
    }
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
