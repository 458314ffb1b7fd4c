//! Headless UI tests for the viewer: egui_kittest without a renderer, so no GPU and
//! no display are needed. Queries go through egui's AccessKit tree.

use std::path::{Path, PathBuf};

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable as _;
use gyrocal_viewer::{APP_NAME, APP_VERSION, FileState, NO_FILE_TEXT, ViewerApp};

/// A harness that draws `app` with [`ViewerApp::show`], run until the UI has settled.
fn harness_for(app: ViewerApp) -> Harness<'static, ViewerApp> {
    let mut harness = Harness::new_ui_state(|ui, app: &mut ViewerApp| app.show(ui), app);
    harness.run();
    harness
}

/// A path in the temp dir that does not exist.
fn missing_path() -> PathBuf {
    let path = std::env::temp_dir()
        .join(format!("gyrocal-viewer-test-{}", std::process::id()))
        .join("no such recording.mcap");
    assert!(
        !path.exists(),
        "test precondition: {} must not exist",
        path.display()
    );
    path
}

fn assert_header_shown(harness: &Harness<'_, ViewerApp>) {
    harness.get_by_label(APP_NAME);
    let version = format!("v{APP_VERSION}");
    harness.get_by_label(&version);
}

#[test]
fn no_file_shows_hint_and_app_name() {
    let harness = harness_for(ViewerApp::new(None));

    assert_header_shown(&harness);
    harness.get_by_label(NO_FILE_TEXT);
    assert!(
        harness.query_by_label_contains("Error").is_none(),
        "no error line expected without a file"
    );
}

#[test]
fn missing_path_shows_error_naming_the_path() {
    let path = missing_path();
    let app = ViewerApp::new(Some(path.clone()));
    assert_eq!(app.file_state(), &FileState::NotFound(path.clone()));
    let harness = harness_for(app);

    assert_header_shown(&harness);
    let expected = format!("Error: file not found: {}", path.display());
    harness.get_by_label(&expected);
    assert!(
        harness.query_by_label(NO_FILE_TEXT).is_none(),
        "the no-file hint must not be shown when a path was given"
    );
}

#[test]
fn existing_file_is_named_and_a_non_mcap_file_is_an_error() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let mut harness = Harness::new_ui_state(
        |ui, app: &mut ViewerApp| app.show(ui),
        ViewerApp::new(Some(path.clone())),
    );
    let start = std::time::Instant::now();
    while harness.state().load_error().is_none() {
        harness.step();
        std::thread::sleep(std::time::Duration::from_millis(5));
        assert!(start.elapsed().as_secs() < 60, "no error reported");
    }
    harness.step();

    assert_header_shown(&harness);
    let expected = format!("File: {}", path.display());
    harness.get_by_label(&expected);
    // The error names the file.
    harness.get_by_label_contains(&format!("Error: {}", path.display()));
    assert!(harness.query_by_label(NO_FILE_TEXT).is_none());
}

#[test]
fn directory_is_reported_as_not_a_file() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let harness = harness_for(ViewerApp::new(Some(path.clone())));

    let expected = format!("Error: not a file: {}", path.display());
    harness.get_by_label(&expected);
}

/// Drives the real `eframe::App` impl (as eframe would), still headless.
#[test]
fn eframe_app_draws_the_same_ui() {
    let path = missing_path();
    let expected = format!("Error: file not found: {}", path.display());
    let mut harness = Harness::new_eframe(move |_cc| ViewerApp::new(Some(path)));
    harness.run();

    assert_header_shown(&harness);
    harness.get_by_label(&expected);
}
