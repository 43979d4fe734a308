//! A session solved from disk gives the same answer whether its samples are read once into
//! memory (what `SessionInput::open` does under the bound: the passes then split between
//! threads) or streamed from the file on every pass (`open_streaming`): the azimuth to 1e-9°
//! and σ to 1e-6 relative, for every solver path — one session with the noise estimated, with
//! the ARW stated, with a calibration, with a tilt; a joint CW + CCW solve with its harmonics;
//! the paper method; and the outlier-checked solve the CLI runs, clean and repaired. In memory
//! means both ways: from the binary twin `samples.bin` the writer leaves, and from the CSV
//! parsed on two threads (a copy of the session without its twin).
use northbench::model::EncoderError;
use northbench::session::SessionSamples;
use northbench::simulate::{Direction, Scenario, Simulator};
use northbench::solve::{
    solve, solve_checked, Checked, Method, SampleSource, SessionInput, Solution, SolveOptions,
};
use std::path::{Path, PathBuf};

fn write(dir: &Path, name: &str, sc: &Scenario) -> PathBuf {
    let d = dir.join(name);
    Simulator::new(sc).write_session(&d).unwrap();
    d
}

fn run(direction: Direction, seed: u64) -> Scenario {
    let mut s = Scenario::default(); // L = 28.2°, θ = 30°, 10°/s
    s.turntable.direction = direction;
    s.sampling.duration_s = 108.0;
    s.sampling.seed = seed;
    s.encoder.error = EncoderError::paper_eq12();
    s.rlg.angle_random_walk_deg_per_sqrt_h = 0.0003;
    s
}

fn assert_same(what: &str, a: &Solution, b: &Solution) {
    assert!(
        (a.azimuth_deg - b.azimuth_deg).abs() < 1e-9,
        "{what}: azimuth {} in memory, {} streamed",
        a.azimuth_deg,
        b.azimuth_deg
    );
    let rel = (a.azimuth_sigma_arcsec / b.azimuth_sigma_arcsec - 1.0).abs();
    assert!(
        rel < 1e-6,
        "{what}: σ {} in memory, {} streamed",
        a.azimuth_sigma_arcsec,
        b.azimuth_sigma_arcsec
    );
    assert_eq!(a.samples, b.samples, "{what}");
    for (x, y) in a.encoder_harmonics.iter().zip(&b.encoder_harmonics) {
        assert!(
            (x.sin_arcsec - y.sin_arcsec).abs() < 1e-7
                && (x.cos_arcsec - y.cos_arcsec).abs() < 1e-7,
            "{what}: harmonic {} differs",
            x.k
        );
    }
}

/// A copy of session `dir` without its binary twin, beside it.
fn without_twin(dir: &Path) -> PathBuf {
    let copy = dir.with_extension("csv-only");
    if !copy.exists() {
        std::fs::create_dir(&copy).unwrap();
        for f in ["session.toml", "samples.csv"] {
            std::fs::copy(dir.join(f), copy.join(f)).unwrap();
        }
    }
    copy
}

/// `dirs` solved with `opts` read into memory from their twins, read into memory from their
/// CSVs, and streamed.
fn all_ways(dirs: &[&Path], opts: &SolveOptions) -> [Solution; 3] {
    let open_memory = |dirs: &[PathBuf]| -> Vec<_> {
        dirs.iter()
            .map(|d| {
                let m = SessionInput::open(d).unwrap();
                assert!(
                    matches!(m.source, SessionSamples::InMemory(_))
                        && m.source.as_slice().is_some(),
                    "a small session is read into memory"
                );
                m
            })
            .collect()
    };
    let with_twins: Vec<PathBuf> = dirs.iter().map(|d| d.to_path_buf()).collect();
    for d in &with_twins {
        assert!(d.join("samples.bin").exists(), "{}: no twin", d.display());
    }
    let csv_only: Vec<PathBuf> = dirs.iter().map(|d| without_twin(d)).collect();
    let streamed: Vec<_> = dirs
        .iter()
        .map(|d| SessionInput::open_streaming(d).unwrap())
        .collect();
    [
        solve(&open_memory(&with_twins), opts).unwrap(),
        solve(&open_memory(&csv_only), opts).unwrap(),
        solve(&streamed, opts).unwrap(),
    ]
}

#[test]
fn in_memory_and_streamed_sessions_solve_alike_on_every_path() {
    let tmp = tempfile::tempdir().unwrap();
    let cw = write(tmp.path(), "cw", &run(Direction::Cw, 3));
    let ccw = write(tmp.path(), "ccw", &run(Direction::Ccw, 4));
    let mut stated = run(Direction::Cw, 5);
    stated.rlg.declare_arw_in_session = true;
    let stated = write(tmp.path(), "stated", &stated);
    let mut tilted = run(Direction::Ccw, 6);
    tilted.turntable.tilt_arcsec = 60.0;
    tilted.turntable.tilt_azimuth_deg = 70.0;
    let tilted = write(tmp.path(), "tilted", &tilted);
    let calibrated = SolveOptions {
        calibration: Some(EncoderError::paper_eq12()),
        ..SolveOptions::default()
    };
    let paper = SolveOptions {
        method: Method::Paper,
        ..calibrated.clone()
    };
    for (what, dirs, opts) in [
        (
            "one session, noise estimated",
            vec![cw.as_path()],
            SolveOptions::default(),
        ),
        (
            "one session, ARW stated",
            vec![stated.as_path()],
            SolveOptions::default(),
        ),
        ("calibrated", vec![cw.as_path()], calibrated.clone()),
        (
            "tilt compensated",
            vec![tilted.as_path()],
            calibrated.clone(),
        ),
        (
            "joint CW + CCW, harmonics",
            vec![cw.as_path(), ccw.as_path()],
            SolveOptions::default(),
        ),
        ("paper method", vec![cw.as_path()], paper),
    ] {
        let [twin, csv, streamed] = all_ways(&dirs, &opts);
        assert_same(&format!("{what} (twin)"), &twin, &streamed);
        assert_same(&format!("{what} (CSV)"), &csv, &streamed);
    }
}

#[test]
fn the_outlier_checked_solve_scans_and_repairs_in_memory_as_it_does_streamed() {
    let tmp = tempfile::tempdir().unwrap();
    let clean = write(tmp.path(), "clean", &run(Direction::Cw, 8));
    // One row with 40 000 extra pulses: a gross outlier the scan finds and a repair removes.
    let hit = tmp.path().join("hit");
    std::fs::create_dir_all(&hit).unwrap();
    for f in ["session.toml", "samples.csv"] {
        std::fs::copy(clean.join(f), hit.join(f)).unwrap();
    }
    let csv = std::fs::read_to_string(hit.join("samples.csv")).unwrap();
    let mut lines: Vec<String> = csv.lines().map(str::to_owned).collect();
    let cols: Vec<&str> = lines[5000].split(',').collect();
    let counts: i64 = cols[2].parse().unwrap();
    lines[5000] = format!("{},{},{}", cols[0], cols[1], counts + 40_000);
    std::fs::write(hit.join("samples.csv"), lines.join("\n") + "\n").unwrap();

    let opts = SolveOptions::default();
    for (dir, repaired) in [(&clean, false), (&hit, true)] {
        let memory = solve_checked(vec![SessionInput::open(dir).unwrap()], &opts, true).unwrap();
        let streamed = solve_checked(
            vec![SessionInput::open_streaming(dir).unwrap()],
            &opts,
            true,
        )
        .unwrap();
        let (
            Checked::Solved {
                solution: m,
                scans: ms,
                ..
            },
            Checked::Solved {
                solution: s,
                scans: ss,
                ..
            },
        ) = (memory, streamed)
        else {
            panic!("{}: not solved", dir.display());
        };
        assert_eq!(
            ms[0].findings_total,
            ss[0].findings_total,
            "{}",
            dir.display()
        );
        assert_eq!(ms[0].findings_total > 0, repaired, "{}", dir.display());
        assert_same(&dir.display().to_string(), &m, &s);
    }
}
