//! Nothing lost: no command modifies its inputs, an existing output is replaced only with
//! `--force`, and a run stopped by Ctrl-C leaves each of its outputs either absent or complete
//! (never a partial file, never a temporary file, never a damaged older output).

use gyrocal_test_support::data;
use std::collections::BTreeMap;
use std::hash::{DefaultHasher, Hash, Hasher};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

fn gyrocal() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gyrocal"))
}

fn ok(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Every file under `dir` with its content hash, length, modification time and permissions.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, (u64, u64, std::time::SystemTime, u32)> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let meta = std::fs::metadata(&p).unwrap();
            let mut h = DefaultHasher::new();
            std::fs::read(&p).unwrap().hash(&mut h);
            #[cfg(unix)]
            let mode = std::os::unix::fs::PermissionsExt::mode(&meta.permissions());
            #[cfg(not(unix))]
            let mode = 0;
            out.insert(p, (h.finish(), meta.len(), meta.modified().unwrap(), mode));
        }
    }
    out
}

/// The gyro fit for one second of swing (this test is about files, not accuracy): too short to
/// place the clock offset unambiguously anywhere in the overlap, or to separate the
/// g-sensitivity from the scale factors, so the search is bounded and G left out.
const NEAR_CLOCKS: [&str; 4] = [
    "--max-time-offset-s",
    "0.5",
    "--terms",
    "K,bias,time_offset",
];

/// A short simulated run kept on disk: recording, rig, true cameras, attitude.
fn fixture(dir: &Path) {
    let out = gyrocal()
        .args(["demo", "--duration-s", "1", "--quiet"])
        .args(NEAR_CLOCKS)
        .arg("--keep")
        .arg(dir)
        .output()
        .unwrap();
    ok(&out, "demo");
    for f in ["willson-tsai/ncc_cd.dat", "star-i.toml"] {
        let name = Path::new(f).file_name().unwrap();
        std::fs::copy(data(f), dir.join(name)).unwrap();
    }
}

/// The commands that write, each as its arguments (inputs from `inp`, outputs into `out`).
fn writing_commands(inp: &Path, out: &Path) -> Vec<(&'static str, Vec<String>)> {
    let p = |base: &Path, s: &str| base.join(s).display().to_string();
    let rig = p(inp, "demo.rig.toml");
    let rec = p(inp, "demo.mcap");
    vec![
        (
            "simulate",
            vec![
                "simulate".into(),
                "-o".into(),
                p(out, "sim.mcap"),
                "--duration-s".into(),
                "0.05".into(),
                "--bin".into(),
                "8".into(),
            ],
        ),
        (
            "calibrate-camera",
            vec![
                "calibrate-camera".into(),
                p(inp, "ncc_cd.dat"),
                "--sensor".into(),
                p(inp, "star-i.toml"),
                "-o".into(),
                p(out, "camera.json"),
            ],
        ),
        (
            "calibrate-cameras",
            vec![
                "calibrate-cameras".into(),
                rig.clone(),
                rec.clone(),
                "-o".into(),
                p(out, "cameras"),
            ],
        ),
        (
            "attitude",
            vec![
                "attitude".into(),
                rig.clone(),
                rec.clone(),
                "--cameras".into(),
                inp.display().to_string(),
                "-o".into(),
                p(out, "attitude.mcap"),
                "--quiet".into(),
            ],
        ),
        (
            "calibrate-gyro",
            vec![
                "calibrate-gyro".into(),
                rig.clone(),
                rec.clone(),
                "--attitude".into(),
                p(inp, "demo.attitude.mcap"),
                "-o".into(),
                p(out, "gyro.json"),
                "--plots".into(),
                p(out, "plots"),
                NEAR_CLOCKS[0].into(),
                NEAR_CLOCKS[1].into(),
                NEAR_CLOCKS[2].into(),
                NEAR_CLOCKS[3].into(),
            ],
        ),
        (
            "run",
            vec![
                "run".into(),
                rig,
                rec,
                "-o".into(),
                p(out, "run"),
                "--quiet".into(),
                NEAR_CLOCKS[0].into(),
                NEAR_CLOCKS[1].into(),
                NEAR_CLOCKS[2].into(),
                NEAR_CLOCKS[3].into(),
            ],
        ),
    ]
}

#[test]
fn inputs_are_never_modified_and_outputs_are_replaced_only_with_force() {
    let inp = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    fixture(inp.path());
    let inputs = snapshot(inp.path());
    let commands = writing_commands(inp.path(), out.path());
    for (name, args) in &commands {
        ok(&gyrocal().args(args).output().unwrap(), name);
        assert_eq!(snapshot(inp.path()), inputs, "{name} modified its inputs");
    }
    let inspect = gyrocal()
        .arg("inspect")
        .arg(inp.path().join("demo.mcap"))
        .output()
        .unwrap();
    ok(&inspect, "inspect");
    assert_eq!(snapshot(inp.path()), inputs, "inspect modified its input");

    // Again: every command refuses, naming --force, and leaves every existing output as it was.
    let outputs = snapshot(out.path());
    assert!(outputs.len() >= 12, "{outputs:?}");
    for (name, args) in &commands {
        let again = gyrocal().args(args).output().unwrap();
        let err = String::from_utf8_lossy(&again.stderr);
        assert!(
            !again.status.success(),
            "{name} replaced its outputs without --force"
        );
        assert!(err.contains("--force"), "{name}: {err}");
        assert_eq!(snapshot(out.path()), outputs, "{name} touched its outputs");
    }
    // With --force each one replaces its outputs (their modification times move on).
    std::thread::sleep(Duration::from_millis(20));
    for (name, args) in &commands {
        let forced = gyrocal().args(args).arg("--force").output().unwrap();
        ok(&forced, name);
    }
    let replaced = snapshot(out.path());
    assert_eq!(
        replaced.keys().collect::<Vec<_>>(),
        outputs.keys().collect::<Vec<_>>()
    );
    for (path, before) in &outputs {
        assert!(
            replaced[path].2 > before.2,
            "{} not replaced",
            path.display()
        );
    }
    assert_eq!(snapshot(inp.path()), inputs);
}

const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Every file under `dir` is complete: no temporary files, JSON parses, MCAP files begin and
/// end with the magic (the footer is written last), PNGs decode, text ends with a newline.
fn assert_complete(dir: &Path) -> usize {
    let files = snapshot(dir);
    for path in files.keys() {
        let name = path.file_name().unwrap().to_string_lossy();
        assert!(
            !name.starts_with('.'),
            "temporary file left: {}",
            path.display()
        );
        let bytes = std::fs::read(path).unwrap();
        match path.extension().and_then(|e| e.to_str()) {
            Some("json") => {
                serde_json::from_slice::<serde_json::Value>(&bytes)
                    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            }
            Some("mcap") => assert!(
                bytes.starts_with(MCAP_MAGIC) && bytes.ends_with(MCAP_MAGIC),
                "{} is not a complete MCAP file",
                path.display()
            ),
            Some("png") => {
                image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            }
            _ => assert!(
                bytes.ends_with(b"\n"),
                "{} does not end with a newline",
                path.display()
            ),
        }
    }
    files.len()
}

/// Runs `args`, sends SIGINT after `delay`, and waits (at most two minutes).
#[cfg(unix)]
fn interrupt_after(args: &[String], delay: Duration) -> (ExitStatus, String) {
    let mut child = gyrocal()
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while start.elapsed() < delay {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    if child.try_wait().unwrap().is_none() {
        let pid = libc::pid_t::try_from(child.id()).unwrap();
        // SAFETY: kill(2) on our own child's pid, which has not been reaped (try_wait said
        // it is running), so the pid cannot have been reused.
        let sent = unsafe { libc::kill(pid, libc::SIGINT) };
        assert_eq!(sent, 0, "kill: {}", std::io::Error::last_os_error());
    }
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut err = String::new();
            std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
            return (status, err);
        }
        assert!(
            Instant::now() < deadline,
            "{args:?} did not stop after SIGINT"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[cfg(unix)]
#[test]
fn ctrl_c_stops_a_long_simulation_and_leaves_nothing() {
    let out = tempfile::tempdir().unwrap();
    let args: Vec<String> = [
        "simulate",
        "-o",
        &out.path().join("long.mcap").display().to_string(),
        "--duration-s",
        "600",
        "--bin",
        "4",
    ]
    .map(String::from)
    .to_vec();
    let started = Instant::now();
    let (status, err) = interrupt_after(&args, Duration::from_millis(1500));
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(err.contains("interrupted"), "{err}");
    // It stopped at the next frame, not at the end of ten simulated minutes.
    assert!(started.elapsed() < Duration::from_secs(60));
    assert_eq!(
        assert_complete(out.path()),
        0,
        "files left: {:?}",
        snapshot(out.path())
    );
}

#[cfg(unix)]
#[test]
fn ctrl_c_at_any_moment_leaves_each_output_absent_or_complete() {
    let inp = tempfile::tempdir().unwrap();
    fixture(inp.path());
    let inputs = snapshot(inp.path());
    let out = tempfile::tempdir().unwrap();
    let run: Vec<String> = writing_commands(inp.path(), out.path())
        .into_iter()
        .find(|(name, _)| *name == "run")
        .unwrap()
        .1;
    // An older complete result in place: --force may replace it, an interruption must not
    // damage it.
    ok(&gyrocal().args(&run).output().unwrap(), "first run");
    let old = snapshot(out.path());
    let mut interrupted = 0;
    let mut completed = 0;
    for ms in [300, 1500, 5000] {
        let mut args = run.clone();
        args.push("--force".into());
        let (status, err) = interrupt_after(&args, Duration::from_millis(ms));
        match status.code() {
            Some(0) => completed += 1,
            Some(130) => {
                interrupted += 1;
                assert!(err.contains("interrupted"), "{err}");
            }
            // Before the handler is installed the signal's default action ends the process.
            None => interrupted += 1,
            Some(c) => panic!("exit {c} after SIGINT at {ms} ms: {err}"),
        }
        // Each output is the old one or a complete new one, and nothing else is there.
        let now = snapshot(out.path());
        assert_eq!(
            now.keys().collect::<Vec<_>>(),
            old.keys().collect::<Vec<_>>(),
            "SIGINT at {ms} ms"
        );
        assert_complete(out.path());
        assert_eq!(snapshot(inp.path()), inputs);
    }
    assert!(interrupted >= 1, "no run was interrupted");
    eprintln!("{interrupted} interrupted, {completed} completed");
}
