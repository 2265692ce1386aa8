//! The HIL suite over a real SocketCAN bus: natively where this kernel has CAN and vcan0 can be
//! made, otherwise inside a stock Debian kernel booted in qemu (the VM runner).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use hil::suite::CaseResult;
use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::policy::{EpisodeRequest, Policy};
use offboard::rig::{PolicyFactory, RigConfig, run_episodes};
use protocol::link::OrientationRequest;

/// Cases the suite has; every one must run and pass.
const CASES: usize = 12;

fn bin_dir() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_hil-suite")).parent().unwrap().to_path_buf()
}

fn native(out: &Path) -> Vec<CaseResult> {
    let output = Command::new(env!("CARGO_BIN_EXE_hil-suite"))
        .args(["--iface", "vcan0", "--out"])
        .arg(out)
        .output()
        .expect("hil-suite runs");
    let text = String::from_utf8_lossy(&output.stdout);
    eprintln!("{text}{}", String::from_utf8_lossy(&output.stderr));
    text.lines()
        .filter_map(|l| {
            let rest = l.strip_prefix("HIL-CASE ")?;
            let mut parts = rest.splitn(3, ' ');
            Some(CaseResult {
                name: parts.next()?.into(),
                passed: parts.next()? == "PASS",
                detail: parts.next().unwrap_or("").into(),
            })
        })
        .collect()
}

/// `HIL_ACCEL=kvm|tcg` pins the VM's accelerator (CI machines may lack a working KVM; this
/// reproduces them); unset, KVM is tried first.
fn accel_from_env() -> hil::vm::Accel {
    match std::env::var("HIL_ACCEL").as_deref() {
        Ok("kvm") => hil::vm::Accel::Kvm,
        Ok("tcg") => hil::vm::Accel::Tcg,
        Ok(other) if !other.is_empty() => panic!("HIL_ACCEL={other:?}: expected kvm or tcg"),
        _ => hil::vm::Accel::Auto,
    }
}

/// Lists every verdict, then fails naming the cases that failed.
fn assert_no_failed_case(cases: &[CaseResult]) {
    for case in cases {
        eprintln!("{:<18} {} {}", case.name, if case.passed { "PASS" } else { "FAIL" }, case.detail);
    }
    let failed: Vec<_> = cases.iter().filter(|c| !c.passed).collect();
    assert!(failed.is_empty(), "failed: {failed:#?}");
}

/// The lockstep successes of the seeds the suite's episodes case runs (1000, 1001, 1002).
fn lockstep_successes() -> Vec<bool> {
    let config = RigConfig::default();
    let geometry = ExpertGeometry::of_cell(&config.cell);
    let make: PolicyFactory =
        Box::new(move || Box::new(ScriptedExpert::new(geometry, ExpertConfig::default())) as Box<dyn Policy + Send>);
    let requests = (0..3)
        .map(|i| EpisodeRequest {
            episode: i + 1,
            seed: 1000 + i,
            orientation: OrientationRequest::Right,
            stop_on_success: true,
            record: false,
        })
        .collect();
    let outcomes = std::sync::Mutex::new(Vec::new());
    run_episodes(&config, make, requests, |o| outcomes.lock().unwrap().push(o.success.succeeded()), |_, _| {})
        .expect("lockstep episodes run");
    outcomes.into_inner().unwrap()
}

#[test]
fn hil_suite_passes_over_vcan() {
    let work = std::env::temp_dir().join(format!("hil-{}", std::process::id()));
    let natively = hil::transport::can_available() && hil::transport::ensure_vcan("vcan0").is_ok();
    let cases = if natively {
        eprintln!("this kernel has CAN: running the suite on vcan0 directly");
        native(&work.join("out"))
    } else {
        eprintln!("no AF_CAN here: running the suite in a VM");
        let options = hil::vm::VmOptions {
            bin_dir: bin_dir(),
            work: work.clone(),
            accel: accel_from_env(),
            timeout: Duration::from_secs(480),
            only: std::env::var("HIL_ONLY").ok(),
        };
        let report = hil::vm::run(&options).unwrap_or_else(|e| panic!("the VM runner failed: {e}"));
        eprintln!("booted with {} in {:.1} s; suite exit {:?}", report.accel, report.boot_seconds, report.exit_code);
        assert_no_failed_case(&report.cases);
        assert_eq!(report.exit_code, Some(0), "hil-suite failed in the guest: {:?}", report.summary);
        report.cases
    };
    assert_no_failed_case(&cases);
    assert_eq!(cases.len(), CASES, "every case ran");
    // The episodes that succeeded over the bus in real time succeed in lockstep too.
    assert_eq!(lockstep_successes(), vec![true; 3]);
    let _ = std::fs::remove_dir_all(&work);
}
