//! `BRIDGEVLA_CPU_KERNELS` forces a CPU kernel path for a whole process: a path this CPU runs is
//! used, one it lacks (or an unknown name) is a clear error at the first kernel call, not a crash.
//! The variable is read once per process, so each case runs this test binary again as a child.

use bridgevla_model::layers::cpu_kernels::{self, CpuKernels};
use bridgevla_model::layers::{gemm, silu_mul};
use candle_core::{Device, Tensor};

/// Set in the child processes: the case to report on.
const CHILD: &str = "BRIDGEVLA_CPU_KERNELS_TEST_CHILD";

/// Runs this binary's `child_reports_its_kernels` alone with `BRIDGEVLA_CPU_KERNELS=value`, and
/// returns its report lines.
fn child(value: &str) -> Vec<String> {
    let exe = std::env::current_exe().unwrap();
    let out = std::process::Command::new(exe)
        .args([
            "--exact",
            "child_reports_its_kernels",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(cpu_kernels::ENV, value)
        .env(CHILD, "1")
        .output()
        .unwrap();
    assert!(out.status.success(), "child for {value:?} failed: {out:?}");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        // The harness may print `test child_reports_its_kernels ... ` on the first line's start.
        .filter_map(|l| l.split_once("REPORT ").map(|(_, r)| r.to_string()))
        .collect()
}

#[test]
fn forced_paths_run_where_the_cpu_has_them_and_fail_clearly_elsewhere() {
    for k in CpuKernels::ALL {
        let report = child(k.name());
        match k.missing_feature() {
            None => assert_eq!(
                report,
                [
                    format!("kernels {}", k.name()),
                    "matmul ok".to_string(),
                    "silu_mul ok".to_string()
                ],
                "{k}"
            ),
            Some(missing) => {
                assert_eq!(report.len(), 3, "{k}: {report:?}");
                for line in &report {
                    assert!(
                        line.contains("error") && line.contains(missing) && line.contains(k.name()),
                        "{k}: {line}"
                    );
                }
            }
        }
    }
    let report = child("sse9");
    assert!(
        report.iter().all(|l| l.contains("names no CPU kernel path")),
        "{report:?}"
    );
    // Unset or empty: the best path.
    assert_eq!(report_kernels(&child("")), CpuKernels::best().name());
}

fn report_kernels(report: &[String]) -> &str {
    report[0].strip_prefix("kernels ").unwrap()
}

/// Not a test of its own: the child process of the test above (it reports nothing unless run as one).
#[test]
fn child_reports_its_kernels() {
    if std::env::var_os(CHILD).is_none() {
        return;
    }
    match cpu_kernels::kernels() {
        Ok(k) => println!("REPORT kernels {}", k.name()),
        Err(e) => println!("REPORT kernels error: {e}"),
    }
    let a = Tensor::ones((8, 16), candle_core::DType::F32, &Device::Cpu).unwrap();
    let b = Tensor::ones((16, 4), candle_core::DType::F32, &Device::Cpu).unwrap();
    match gemm::matmul(&a, &b) {
        Ok(c) => {
            assert_eq!(c.to_vec2::<f32>().unwrap(), vec![vec![16f32; 4]; 8]);
            println!("REPORT matmul ok");
        }
        Err(e) => println!("REPORT matmul error: {e}"),
    }
    match silu_mul(&a, &a) {
        Ok(_) => println!("REPORT silu_mul ok"),
        Err(e) => println!("REPORT silu_mul error: {e}"),
    }
}
