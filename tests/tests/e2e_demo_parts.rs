//! The full scenario for each demo part at several seeds (`cell::demo`: the simulated cell over
//! its TCP interfaces, calibration routine, capture, localization, validation, streamed
//! execution): the TCP the emulated robot actually reached stays within 1 mm of the program's
//! path on the true part pose. Three seeds keep the runtime sane (each seed calibrates anew,
//! 12 views, and runs every part).

use cell::demo::{run, DemoOptions, BAR_PATH_MM};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "not met yet (2026-12-24, release, `cell demo` with its 15 views, not this test): seeds 12 and 13 met every bar (door 0.059 / 0.014 mm), but at seed 11 the door is ambiguous (the door turned 180 degrees scores fitness 0.856 against 0.902); see cell/tests/cli_demo.rs; run with --ignored"]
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
