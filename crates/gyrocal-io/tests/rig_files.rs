//! Rig files: the paper rig round-trips, every kind of error names the file, the field and the
//! problem, and the examples in tests/data/rigs parse.

use gyrocal_io::files::camera_file::{CAMERA_FORMAT, CameraFile};
use gyrocal_io::files::rig::{Rig, ScreenId, parse_markers};
use nalgebra::{Matrix3, Vector2};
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
    files.push((
        "paper-surveyed.toml".to_owned(),
        format!(
            "{SURVEYED_HEADER}{}",
            paper_surveyed_from(full.clone()).to_toml()
        ),
    ));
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

/// The comment at the head of tests/data/rigs/paper-surveyed.toml.
const SURVEYED_HEADER: &str = "# The paper rig with its true cameras and the reference's own uncertainties:\n\
# a survey of 0.1 mm per coordinate, beam angles measured to 2e-5 rad, screens flat to 0.5 mm.\n";

/// `paper-with-cameras.toml` with the uncertainties of `paper-surveyed.toml`.
fn paper_surveyed_from(mut rig: Rig) -> Rig {
    rig.name = "paper rig with its true cameras, surveyed".into();
    rig.marker_sigma_mm = Some(0.1);
    rig.beams.alpha_sigma_rad = Some(2e-5);
    rig.beams.beta_sigma_rad = Some(2e-5);
    rig.screen1.flatness_mm = Some(0.5);
    rig.screen2.flatness_mm = Some(0.5);
    rig
}

#[test]
fn surveyed_example() {
    let rig = Rig::read(&data().join("paper-surveyed.toml")).unwrap();
    assert_eq!(rig.marker_sigma_mm, Some(0.1));
    assert_eq!(rig.beams.angle_sigmas(), [2e-5, 2e-5]);
    assert_eq!(rig.screen1.flatness(), 0.5);
    assert_eq!(rig.screen2.flatness(), 0.5);
    assert!(rig.exact_sources().is_empty());
    for m in rig.all_markers() {
        let c = rig.marker_covariance(m.id).unwrap();
        assert!((c - Matrix3::identity() * 0.01).amax() < 1e-15, "{c}");
    }
    assert_eq!(rig.marker_covariance(999), None);
    let paper = Rig::paper();
    for (a, b) in rig.cameras.iter().zip(&paper.cameras) {
        assert_eq!(a.model, b.model);
    }
    // Round trip.
    let back = parse(&rig.to_toml()).unwrap();
    let mut expected = rig.clone();
    for c in &mut expected.cameras {
        c.model = None;
    }
    assert_eq!(back, expected);
}

#[test]
fn absent_uncertainties_mean_exact() {
    let rig = parse(MINIMAL).unwrap();
    assert_eq!(
        rig.exact_sources(),
        ["marker survey", "beam angles", "screen flatness"]
    );
    assert_eq!(rig.marker_covariance(1), Some(Matrix3::zeros()));
    assert_eq!(rig.marker_covariance(3), None);
    assert_eq!(rig.beams.angle_sigmas(), [0.0, 0.0]);
    assert_eq!(rig.screen1.flatness(), 0.0);
    assert!(!rig.to_toml().contains("sigma"));
    assert!(!rig.to_toml().contains("flatness"));
    assert_eq!(Rig::paper().exact_sources().len(), 3);
    // One sigma or one screen is enough to take a source as uncertain; explicit zeros are exact.
    let rig = parse(&MINIMAL.replace(
        "beta_rad = -0.087\n",
        "beta_rad = -0.087\nbeta_sigma_rad = 1e-5\n",
    ))
    .unwrap();
    assert_eq!(rig.beams.angle_sigmas(), [0.0, 1e-5]);
    assert_eq!(rig.exact_sources(), ["marker survey", "screen flatness"]);
    let rig = parse(&MINIMAL.replace(
        "normal = [-1.0, 0.0, 0.0]\n",
        "normal = [-1.0, 0.0, 0.0]\nflatness_mm = 0.3\n",
    ))
    .unwrap();
    assert_eq!((rig.screen1.flatness(), rig.screen2.flatness()), (0.0, 0.3));
    assert_eq!(rig.exact_sources(), ["marker survey", "beam angles"]);
    let rig = parse(&format!(
        "marker_sigma_mm = 0.0\n{}",
        MINIMAL.replace("id = 2\n", "id = 2\nsigma_mm = 0.0\n")
    ))
    .unwrap();
    assert_eq!(rig.exact_sources().len(), 3);
    let rig = parse(&MINIMAL.replace("id = 2\n", "id = 2\nsigma_mm = 0.2\n")).unwrap();
    assert_eq!(rig.exact_sources(), ["beam angles", "screen flatness"]);
}

/// A rig with every uncertainty field: the rig's sigma, a marker's own sigma (also zero) and a
/// marker's own covariance.
fn with_every_uncertainty() -> String {
    let text = MINIMAL
        .replace(
            "beta_rad = -0.087\n",
            "beta_rad = -0.087\nalpha_sigma_rad = 2e-5\nbeta_sigma_rad = 3e-5\n",
        )
        .replace(
            "normal = [1.0, 0.0, 0.0]\n",
            "normal = [1.0, 0.0, 0.0]\nflatness_mm = 0.5\n",
        )
        .replace(
            "normal = [-1.0, 0.0, 0.0]\n",
            "normal = [-1.0, 0.0, 0.0]\nflatness_mm = 0.25\n",
        )
        .replace("id = 1\n", "id = 1\nsigma_mm = 0.2\n")
        .replace(
            "id = 2\n",
            "id = 2\ncovariance_mm2 = [[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.01]]\n",
        )
        .replace(
            "[topics]",
            "[[markers]]\nid = 3\nworld_mm = [3500.0, 0.0, 0.0]\n\
             [[markers]]\nid = 4\nworld_mm = [3500.0, 1.0, 0.0]\nsigma_mm = 0.0\n[topics]",
        );
    format!("marker_sigma_mm = 0.05\n{text}")
}

#[test]
fn marker_covariances() {
    let rig = parse(&with_every_uncertainty()).unwrap();
    assert_eq!(
        rig.marker_covariance(1),
        Some(Matrix3::identity() * (0.2 * 0.2))
    );
    assert_eq!(
        rig.marker_covariance(2),
        Some(Matrix3::new(
            0.04, 0.01, 0.0, 0.01, 0.09, 0.0, 0.0, 0.0, 0.01
        ))
    );
    // Without one of its own, the rig's; a marker's own zero overrides it.
    assert_eq!(
        rig.marker_covariance(3),
        Some(Matrix3::identity() * (0.05 * 0.05))
    );
    assert_eq!(rig.marker_covariance(4), Some(Matrix3::zeros()));
    assert_eq!(rig.marker_covariance(5), None);
    assert_eq!(rig.beams.angle_sigmas(), [2e-5, 3e-5]);
    assert_eq!(
        (rig.screen1.flatness(), rig.screen2.flatness()),
        (0.5, 0.25)
    );
    assert!(rig.exact_sources().is_empty());
    // An all-zero covariance is exact.
    let rig = parse(&MINIMAL.replace(
        "id = 2\n",
        "id = 2\ncovariance_mm2 = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]\n",
    ))
    .unwrap();
    assert_eq!(rig.marker_covariance(2), Some(Matrix3::zeros()));
    assert_eq!(rig.exact_sources().len(), 3);
}

#[test]
fn uncertainties_round_trip() {
    let rig = parse(&with_every_uncertainty()).unwrap();
    let text = rig.to_toml();
    for field in [
        "marker_sigma_mm",
        "alpha_sigma_rad",
        "beta_sigma_rad",
        "flatness_mm",
        "sigma_mm = 0.2",
        "covariance_mm2",
    ] {
        assert!(text.contains(field), "{field} not written:\n{text}");
    }
    let back = parse(&text).unwrap();
    assert_eq!(back, rig);
    assert_eq!(back.to_toml(), text);
    for id in 1..=4 {
        assert_eq!(back.marker_covariance(id), rig.marker_covariance(id));
    }
    // The surveyed paper rig too.
    let surveyed = paper_surveyed_from(Rig::paper());
    let mut expected = surveyed.clone();
    for c in &mut expected.cameras {
        c.model = None;
    }
    assert_eq!(parse(&surveyed.to_toml()).unwrap(), expected);
}

#[test]
fn bad_uncertainties() {
    for (text, field, what) in [
        (
            format!("marker_sigma_mm = -0.1\n{MINIMAL}"),
            "`marker_sigma_mm`",
            "non-negative",
        ),
        (
            format!("marker_sigma_mm = nan\n{MINIMAL}"),
            "`marker_sigma_mm`",
            "finite",
        ),
        (
            MINIMAL.replace("id = 2\n", "id = 2\nsigma_mm = -0.1\n"),
            "`markers[1].sigma_mm`",
            "marker 2",
        ),
        (
            MINIMAL.replace("id = 1\n", "id = 1\nsigma_mm = inf\n"),
            "`markers[0].sigma_mm`",
            "finite",
        ),
        (
            MINIMAL.replace(
                "beta_rad = -0.087\n",
                "beta_rad = -0.087\nalpha_sigma_rad = -2e-5\n",
            ),
            "`beams.alpha_sigma_rad`",
            "non-negative",
        ),
        (
            MINIMAL.replace(
                "beta_rad = -0.087\n",
                "beta_rad = -0.087\nbeta_sigma_rad = nan\n",
            ),
            "`beams.beta_sigma_rad`",
            "finite",
        ),
        (
            MINIMAL.replace(
                "normal = [1.0, 0.0, 0.0]\n",
                "normal = [1.0, 0.0, 0.0]\nflatness_mm = -0.5\n",
            ),
            "`screen1.flatness_mm`",
            "non-negative",
        ),
        (
            MINIMAL.replace(
                "normal = [-1.0, 0.0, 0.0]\n",
                "normal = [-1.0, 0.0, 0.0]\nflatness_mm = inf\n",
            ),
            "`screen2.flatness_mm`",
            "finite",
        ),
        (
            MINIMAL.replace(
                "id = 2\n",
                "id = 2\nsigma_mm = 0.1\ncovariance_mm2 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n",
            ),
            "`markers[1].covariance_mm2`",
            "not both",
        ),
        (
            MINIMAL.replace(
                "id = 2\n",
                "id = 2\ncovariance_mm2 = [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n",
            ),
            "`markers[1].covariance_mm2`",
            "not symmetric",
        ),
        (
            MINIMAL.replace(
                "id = 2\n",
                "id = 2\ncovariance_mm2 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]\n",
            ),
            "`markers[1].covariance_mm2`",
            "not positive definite",
        ),
        (
            // Positive semi-definite only: rejected.
            MINIMAL.replace(
                "id = 1\n",
                "id = 1\ncovariance_mm2 = [[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n",
            ),
            "`markers[0].covariance_mm2`",
            "not positive definite",
        ),
        (
            MINIMAL.replace(
                "id = 1\n",
                "id = 1\ncovariance_mm2 = [[1.0, 0.0, 0.0], [0.0, nan, 0.0], [0.0, 0.0, 1.0]]\n",
            ),
            "`markers[0].covariance_mm2`",
            "not finite",
        ),
    ] {
        let e = err(&text);
        assert!(e.contains(field) && e.contains(what), "{field}: {e}");
    }
    // Symmetric within the relative tolerance passes.
    parse(&MINIMAL.replace(
        "id = 2\n",
        "id = 2\ncovariance_mm2 = [[1.0, 0.5, 0.0], [0.5000000000001, 1.0, 0.0], [0.0, 0.0, 1.0]]\n",
    ))
    .unwrap();
    // Not 3 x 3: a parse error in the marker's table.
    let e = err(&MINIMAL.replace(
        "id = 2\n",
        "id = 2\ncovariance_mm2 = [[1.0, 0.0], [0.0, 1.0]]\n",
    ));
    assert!(e.contains("markers[1]") && e.contains("line"), "{e}");
    let e = err(&MINIMAL.replace("id = 2\n", "id = 2\nsigma = 0.1\n"));
    assert!(e.contains("unknown field `sigma`"), "{e}");
}

#[test]
fn marker_file_sigmas() {
    let m = parse_markers("1 0 0 0 0.2\n2 1 1 1\n3 2 2 2 0 # exact\n").unwrap();
    assert_eq!(
        m.iter().map(|m| m.sigma_mm).collect::<Vec<_>>(),
        [Some(0.2), None, Some(0.0)]
    );
    for (bad, what) in [
        ("1 0 0 0 x\n", "sigma_mm `x`"),
        ("1 0 0 0 -0.1\n", "non-negative"),
        ("1 0 0 0 nan\n", "finite"),
        ("1 0 0 0 0.1 0.2\n", "found 6 fields"),
    ] {
        let (line, why) = parse_markers(&format!("# survey\n{bad}")).unwrap_err();
        assert_eq!(line, 2, "{bad}");
        assert!(why.contains(what), "{bad}: {why}");
    }
    // Through a rig: the file's sigmas, the rig's for the others, and the file line on error.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.toml");
    std::fs::write(
        dir.path().join("m.txt"),
        "# id x y z sigma\n7 0 0 0 0.3\n8 1 1 1\n",
    )
    .unwrap();
    std::fs::write(
        &path,
        format!("markers_file = \"m.txt\"\nmarker_sigma_mm = 0.1\n{MINIMAL}"),
    )
    .unwrap();
    let rig = Rig::read(&path).unwrap();
    assert_eq!(rig.marker_covariance(7), Some(Matrix3::identity() * 0.09));
    let c8 = rig.marker_covariance(8).unwrap();
    assert!((c8 - Matrix3::identity() * 0.01).amax() < 1e-15);
    // Resolving keeps the file's sigmas inline.
    let resolved = rig.resolved();
    let back = parse(&resolved.to_toml()).unwrap();
    assert_eq!(back.marker_covariance(7), rig.marker_covariance(7));
    assert_eq!(back.marker_covariance(8), rig.marker_covariance(8));
    std::fs::write(dir.path().join("m.txt"), "7 0 0 0 0.3\n\n8 1 1 1 big\n").unwrap();
    let e = Rig::read(&path).unwrap_err().to_string();
    assert!(
        e.contains("rig.toml")
            && e.contains("`markers_file`")
            && e.contains("m.txt line 3")
            && e.contains("sigma_mm `big`"),
        "{e}"
    );
}
