//! Rig files: the paper rig round-trips, every kind of error names the file, the field and the
//! problem, and the examples in tests/data/rigs parse.

use gyrocal_io::files::camera_file::{CAMERA_FORMAT, CameraFile};
use gyrocal_io::files::rig::{Rig, ScreenId, parse_markers};
use nalgebra::Vector2;
use std::path::{Path, PathBuf};

fn data() -> PathBuf {
    gyrocal_test_support::data("rigs")
}

/// A small valid rig, as text, for the error tests to break.
const MINIMAL: &str = r#"
name = "minimal"
[beams]
alpha_rad = 0.087
beta_rad = -0.087
[screen1]
centre_mm = [-3500.0, 0.0, 0.0]
normal = [1.0, 0.0, 0.0]
width_mm = 7000.0
height_mm = 6000.0
[screen2]
centre_mm = [3500.0, 0.0, 0.0]
normal = [-1.0, 0.0, 0.0]
width_mm = 7000.0
height_mm = 6000.0
[[cameras]]
id = "cam1"
watches = "screen2"
topic = "/cam1/image"
sensor = { ncx = 1280, nfx = 1280, dx = 0.012, dy = 0.012, width = 1280, height = 1024 }
[[cameras]]
id = "cam3"
watches = "screen1"
topic = "/cam3/image"
sensor = { ncx = 1280, nfx = 1280, dx = 0.012, dy = 0.012, width = 1280, height = 1024 }
[[markers]]
id = 1
world_mm = [-3500.0, -3000.0, -2500.0]
[[markers]]
id = 2
world_mm = [-3500.0, 3000.0, -2500.0]
[topics]
gyro = "/imu"
marker = "/calibration/marker"
"#;

fn parse(text: &str) -> Result<Rig, String> {
    Rig::parse(text, Path::new("rig.toml"), None).map_err(|e| e.to_string())
}

fn err(text: &str) -> String {
    let e = parse(text).unwrap_err();
    assert!(e.contains("rig.toml"), "{e}");
    e
}

#[test]
fn minimal_parses() {
    let rig = parse(MINIMAL).unwrap();
    assert_eq!(rig.cameras.len(), 2);
    assert_eq!(rig.cameras[0].watches, ScreenId::Screen2);
    assert_eq!(rig.cameras[0].sensor.ncx, 1280.0);
    assert_eq!(rig.beams.separation_mm, None);
}

#[test]
fn paper_rig_round_trips_and_sees_its_screens() {
    let rig = Rig::paper();
    rig.validate(Path::new("paper")).unwrap();
    let text = rig.to_toml();
    let back = parse(&text).unwrap();
    let mut expected = rig.clone();
    for c in &mut expected.cameras {
        c.model = None;
    }
    assert_eq!(back, expected);
    assert_eq!(back.to_toml(), text);
    assert_eq!(rig.markers.len(), 2 * (42 + 4));
    // Each camera sees the whole opposite screen with a margin, and about 40 of its markers.
    for c in &rig.cameras {
        let cam = c.model.unwrap();
        let screen = rig.screen(c.watches);
        for corner in screen.corners() {
            let p = cam.project(&corner).unwrap();
            let (w, h) = (f64::from(cam.sensor.width), f64::from(cam.sensor.height));
            assert!(
                p.x > 20.0 && p.y > 20.0 && p.x < w - 20.0 && p.y < h - 20.0,
                "{}: corner at {p:?}",
                c.id
            );
        }
        let seen = rig
            .markers
            .iter()
            .filter(|m| {
                cam.project(&m.world_mm.into())
                    .is_ok_and(|p: Vector2<f64>| {
                        p.x > 0.0 && p.y > 0.0 && p.x < 1279.0 && p.y < 1023.0
                    })
            })
            .count();
        assert!((42..=46).contains(&seen), "{}: {seen} markers", c.id);
    }
    // Binning keeps the field of view.
    let small = Rig::paper_binned(4);
    let (a, b) = (
        rig.cameras[0].model.unwrap(),
        small.cameras[0].model.unwrap(),
    );
    let p = nalgebra::Vector3::new(3500.0, 1000.0, 500.0);
    let full = a.project(&p).unwrap().add_scalar(0.5) / 4.0;
    assert!((full.add_scalar(-0.5) - b.project(&p).unwrap()).norm() < 1e-9);
}

#[test]
fn missing_required_field() {
    let e = err(&MINIMAL.replace("beta_rad = -0.087\n", ""));
    assert!(
        e.contains("missing field `beta_rad`") && e.contains("[beams]"),
        "{e}"
    );
    let e = err(&MINIMAL.replace("topic = \"/cam3/image\"\n", ""));
    assert!(
        e.contains("missing field `topic`") && e.contains("cameras[1]"),
        "{e}"
    );
}

#[test]
fn unknown_field() {
    let e = err(&MINIMAL.replace(
        "width_mm = 7000.0\nheight_mm = 6000.0\n[[cameras]]",
        "width_mm = 7000.0\nheight_mm = 6000.0\ncolour = 3\n[[cameras]]",
    ));
    assert!(
        e.contains("unknown field `colour`") && e.contains("[screen2]"),
        "{e}"
    );
    let e = err(&MINIMAL.replace(
        "dy = 0.012, width = 1280, height = 1024 }\n[[cameras]]",
        "dy = 0.012, width = 1280, height = 1024, pitch = 1 }\n[[cameras]]",
    ));
    assert!(
        e.contains("unknown field `pitch`") && e.contains("cameras[0]"),
        "{e}"
    );
    let e = err(&format!("alpha_deg = 5.0\n{MINIMAL}"));
    assert!(
        e.contains("unknown field `alpha_deg`") && e.contains("top level"),
        "{e}"
    );
}

#[test]
fn bad_values() {
    let e = err(&MINIMAL.replace("alpha_rad = 0.087", "alpha_rad = 5.0"));
    assert!(
        e.contains("`beams.alpha_rad`") && e.contains("radians"),
        "{e}"
    );
    let e = err(&MINIMAL.replace("alpha_rad = 0.087", "alpha_rad = -0.087"));
    assert!(e.contains("`beams`") && e.contains("parallel"), "{e}");
    let e = err(&MINIMAL.replacen("dx = 0.012", "dx = -0.012", 1));
    assert!(
        e.contains("`cameras[0].sensor.dx`") && e.contains("positive"),
        "{e}"
    );
    let e = err(&MINIMAL.replacen("width_mm = 7000.0", "width_mm = 0.0", 1));
    assert!(e.contains("`screen1.width_mm`"), "{e}");
    let e = err(&MINIMAL.replace("normal = [-1.0, 0.0, 0.0]", "normal = [-1.0, 0.5, 0.0]"));
    assert!(
        e.contains("`screen2.normal`") && e.contains("parallel"),
        "{e}"
    );
    let e = err(&MINIMAL.replace("normal = [-1.0, 0.0, 0.0]", "normal = [1.0, 0.0, 0.0]"));
    assert!(e.contains("`screen2.normal`"), "{e}");
    let e = err(&MINIMAL.replace("normal = [1.0, 0.0, 0.0]", "normal = [-1.0, 0.0, 0.0]"));
    assert!(
        e.contains("`screen1.normal`") && e.contains("into the room"),
        "{e}"
    );
    let e = err(&MINIMAL.replace("watches = \"screen1\"", "watches = \"screen2\""));
    assert!(e.contains("no camera watches screen1"), "{e}");
    let e = err(&MINIMAL.replace("alpha_rad = 0.087", "alpha_rad = \"five\""));
    assert!(e.contains("[beams]") && e.contains("line 4"), "{e}");
}

#[test]
fn dangling_references() {
    let e = err(&MINIMAL.replace("watches = \"screen1\"", "watches = \"screen3\""));
    assert!(
        e.contains("unknown variant `screen3`") && e.contains("cameras[1]"),
        "{e}"
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.toml");
    std::fs::write(
        &path,
        MINIMAL.replace(
            "topic = \"/cam1/image\"\n",
            "topic = \"/cam1/image\"\ncalibration = \"missing.json\"\n",
        ),
    )
    .unwrap();
    let e = Rig::read(&path).unwrap_err().to_string();
    assert!(
        e.contains("rig.toml")
            && e.contains("`cameras[0].calibration`")
            && e.contains("missing.json"),
        "{e}"
    );
    std::fs::write(&path, format!("markers_file = \"nope.txt\"\n{MINIMAL}")).unwrap();
    let e = Rig::read(&path).unwrap_err().to_string();
    assert!(
        e.contains("`markers_file`") && e.contains("nope.txt"),
        "{e}"
    );
}

#[test]
fn duplicates() {
    let e = err(&MINIMAL.replace("id = \"cam3\"", "id = \"cam1\""));
    assert!(
        e.contains("`cameras[1].id`") && e.contains("duplicate camera id `cam1`"),
        "{e}"
    );
    let e = err(&MINIMAL.replace("topic = \"/cam3/image\"", "topic = \"/cam1/image\""));
    assert!(
        e.contains("`cameras[1].topic`") && e.contains("duplicate topic"),
        "{e}"
    );
    let e = err(&MINIMAL.replace("topic = \"/cam3/image\"", "topic = \"/imu\""));
    assert!(e.contains("duplicate topic `/imu`"), "{e}");
    let e = err(&MINIMAL.replace("id = 2\n", "id = 1\n"));
    assert!(
        e.contains("`markers[1].id`") && e.contains("duplicate marker id 1"),
        "{e}"
    );
    // Across the inline markers and the marker file.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("m.txt"), "# id x y z\n7 0 0 0\n2 1 1 1\n").unwrap();
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, format!("markers_file = \"m.txt\"\n{MINIMAL}")).unwrap();
    let e = Rig::read(&path).unwrap_err().to_string();
    assert!(
        e.contains("`markers_file.id`") && e.contains("duplicate marker id 2"),
        "{e}"
    );
}

#[test]
fn calibration_sensor_must_match() {
    let dir = tempfile::tempdir().unwrap();
    let paper = Rig::paper();
    let mut cam = paper.cameras[0].model.unwrap();
    let file = CameraFile {
        format: CAMERA_FORMAT.into(),
        camera: cam,
        calibration: None,
    };
    std::fs::write(dir.path().join("cam1.json"), file.to_json()).unwrap();
    let path = dir.path().join("rig.toml");
    let with_cal = MINIMAL.replace(
        "topic = \"/cam1/image\"\n",
        "topic = \"/cam1/image\"\ncalibration = \"cam1.json\"\n",
    );
    std::fs::write(&path, &with_cal).unwrap();
    let rig = Rig::read(&path).unwrap();
    assert_eq!(rig.cameras[0].model, Some(cam));
    cam.sensor.dx = 0.01;
    let file = CameraFile {
        format: CAMERA_FORMAT.into(),
        camera: cam,
        calibration: None,
    };
    std::fs::write(dir.path().join("cam1.json"), file.to_json()).unwrap();
    let e = Rig::read(&path).unwrap_err().to_string();
    assert!(
        e.contains("`cameras[0].calibration`") && e.contains("differs"),
        "{e}"
    );
}

#[test]
fn marker_files() {
    let m = parse_markers("# survey\n1 0 0 0\n\n2 1.5 -2 3 # post\n").unwrap();
    assert_eq!(m.len(), 2);
    assert_eq!(m[1].world_mm, [1.5, -2.0, 3.0]);
    assert_eq!(parse_markers("1 0 0\n").unwrap_err().0, 1);
    assert!(
        parse_markers("1 0 0 0\nx 0 0 0\n")
            .unwrap_err()
            .1
            .contains("id `x`")
    );
}

#[test]
fn examples_parse() {
    let mut n = 0;
    for entry in std::fs::read_dir(data()).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "toml") {
            let rig = Rig::read(&p).unwrap_or_else(|e| panic!("{e}"));
            assert!(!rig.all_markers().is_empty(), "{}", p.display());
            n += 1;
        }
    }
    assert!(n >= 2);
    let full = Rig::read(&data().join("paper-with-cameras.toml")).unwrap();
    let paper = Rig::paper();
    for (a, b) in full.cameras.iter().zip(&paper.cameras) {
        assert_eq!(a.model, b.model);
    }
}

/// The example rigs of tests/data/rigs are what the code produces: a change to the paper rig
/// that is not reflected in them fails here. Set `GYROCAL_REGENERATE_EXAMPLES=1` to rewrite them.
#[test]
fn examples_match_the_paper_rig() {
    let paper = Rig::paper();
    let mut files = vec![("paper.toml".to_owned(), paper.to_toml())];
    let mut full = paper.clone();
    for c in &mut full.cameras {
        let name = format!("paper-{}.json", c.id);
        let file = CameraFile {
            format: CAMERA_FORMAT.into(),
            camera: c.model.unwrap(),
            calibration: None,
        };
        files.push((name.clone(), file.to_json()));
        c.calibration = Some(name.into());
    }
    full.name = "paper rig with its true cameras".into();
    files.push(("paper-with-cameras.toml".to_owned(), full.to_toml()));
    let regenerate = std::env::var_os("GYROCAL_REGENERATE_EXAMPLES").is_some();
    for (name, text) in files {
        let path = data().join(&name);
        if regenerate {
            std::fs::write(&path, &text).unwrap();
        }
        let on_disk = std::fs::read_to_string(&path).unwrap();
        assert_eq!(
            on_disk,
            text,
            "{} is stale: rerun with GYROCAL_REGENERATE_EXAMPLES=1",
            path.display()
        );
    }
}
