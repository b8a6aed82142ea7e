//! The full scenario for each demo part at several seeds (`cell::demo`: the simulated cell over
//! its TCP interfaces, calibration routine, capture, localization, validation, streamed
//! execution): the TCP the emulated robot actually reached stays within 1 mm of the program's
//! path on the true part pose. Three seeds keep the runtime sane (each seed calibrates anew,
//! 12 views, and runs every part): about 6.5 minutes on the 2-core machine (test profile).
//! Its paths depend on the servo stream's timing: the emulator's servers have their own
//! runtime at real-time priority and each program is one stream, because the bursts and gaps
//! those prevent moved the robot off its path by 1-19 mrad on a loaded host; and programs are
//! timed at `JobLimits::max_stream_joint_speed`, because at the arm's full speed a few missed
//! servo cycles did the same (`cell/tests/jobs_stream_speed.rs`; BENCHMARKS.md, demo section).

use cell::demo::{run, DemoOptions, BAR_PATH_MM};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_demo_part_follows_its_true_path_within_a_millimetre() {
    let mut worst: Vec<String> = Vec::new();
    for seed in [11u64, 12, 13] {
        let out = std::env::temp_dir().join(format!("e2e-demo-{}-{seed}", std::process::id()));
        let opts = DemoOptions {
            seed: Some(seed),
            out: out.clone(),
            views: 12,
            artifacts: false,
            ..Default::default()
        };
        let r = run(&opts).await.expect("the demo runs");
        assert!(r.parts.len() >= 2, "seed {seed}: {:?}", r.parts);
        for p in &r.parts {
            assert!(
                p.executed,
                "seed {seed} {}: not executed: {:?}",
                p.name, p.error
            );
            let e = p.path_error_mm.expect("path error measured");
            worst.push(format!("seed {seed} {}: {e:.4} mm", p.name));
            assert!(
                e <= BAR_PATH_MM,
                "seed {seed} {}: path error {e} mm (localization {:?} mm)",
                p.name,
                p.localization_error_mm
            );
            assert!(
                e > 0.0,
                "seed {seed} {}: a zero path error is not a measurement",
                p.name
            );
        }
        let _ = std::fs::remove_dir_all(&out);
    }
    eprintln!("{}", worst.join("\n"));
}
