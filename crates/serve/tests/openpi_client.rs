//! openpi's Python client (`openpi-client` from PyPI) drives the server unchanged. Runs with the interpreter
//! in `BRIDGEVLA_PYTHON` (the set-up script makes a virtual environment with openpi-client and points this
//! variable at it), else `python3`; where neither can import `openpi_client` the test reports a `python` skip
//! (`bridgevla_model::testing`), which `BRIDGEVLA_REQUIRE=python` turns into a failure.

mod common;

use std::process::Command;

use bridgevla_model::testing::report_skip;
use bridgevla_serve::{ServerConfig, spawn};
use common::{EchoPolicy, K};

fn python() -> Option<String> {
    let candidates = std::env::var("BRIDGEVLA_PYTHON")
        .into_iter()
        .chain(["python3".to_string()]);
    candidates.into_iter().find(|py| {
        Command::new(py)
            .args(["-c", "import openpi_client"])
            .output()
            .is_ok_and(|o| o.status.success())
    })
}

#[test]
fn openpi_client_round_trip() {
    let Some(py) = python() else {
        report_skip(
            "python",
            "openpi_client_round_trip",
            "no Python here imports openpi_client (scripts/setup.sh installs it)",
        );
        return;
    };
    let server = spawn("127.0.0.1:0", EchoPolicy::default(), ServerConfig::default()).expect("bind");
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/python/openpi_client_roundtrip.py"
    );
    let out = Command::new(&py)
        .args([script, "127.0.0.1", &server.local_addr.port().to_string()])
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "openpi client failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().expect("a JSON line");
    let v: serde_json::Value = serde_json::from_str(last).expect("JSON");
    assert_eq!(v["metadata_horizon"], K);
    assert_eq!(v["actions_shape"], serde_json::json!([K, 14]));
    assert_eq!(v["actions_dtype"], "<f4");
    // EchoPolicy: prompt number 5 + first byte 200 / 1000, times 1e-3.
    assert!((v["first"].as_f64().unwrap() - 5.2e-3).abs() < 1e-7, "{v}");
    assert_eq!(v["gripper_row0"], serde_json::json!([0.0, 0.0]));
    assert_eq!(v["target_shape"], serde_json::json!([K, 7]));
    assert_eq!(v["wrist3d_shape"], serde_json::json!([K, 6]));
    for key in [
        "actions",
        "eef6d",
        "eef_target/left",
        "eef_target/right",
        "gripper",
        "server_timing",
        "wrist3d",
    ] {
        assert!(
            v["keys"].as_array().unwrap().iter().any(|k| k == key),
            "reply lacks {key}: {v}"
        );
    }
    server.shutdown();
}
