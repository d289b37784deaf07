//! `rankformer bench attention`: each record names the kernel path it ran, the generic path
//! can be forced on any CPU (`RANKFORMER_KERNELS=generic`), and a misspelt choice is an error.

mod common;

use common::bin;

fn attention_json(kernels: Option<&str>) -> (i32, String, String) {
    let mut cmd = bin();
    cmd.args([
        "bench",
        "attention",
        "--reps",
        "2",
        "--shape",
        "temporal",
        "--format",
        "json",
    ]);
    if let Some(k) = kernels {
        cmd.env("RANKFORMER_KERNELS", k);
    } else {
        cmd.env_remove("RANKFORMER_KERNELS");
    }
    let out = cmd.output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn kernels_of(json: &str) -> Vec<String> {
    let v: serde_json::Value = serde_json::from_str(json).unwrap();
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| r["kernels"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn every_record_names_the_kernel_path_and_generic_can_be_forced() {
    let (code, out, err) = attention_json(None);
    assert_eq!(code, 0, "{err}");
    let auto = kernels_of(&out);
    assert_eq!(auto.len(), 2, "forward and forward+backward");
    assert!(
        auto.iter()
            .all(|k| k.starts_with("avx512") || k.contains("no AVX-512F")),
        "{auto:?}"
    );
    let (code, out, err) = attention_json(Some("generic"));
    assert_eq!(code, 0, "{err}");
    let forced = kernels_of(&out);
    assert!(
        forced.iter().all(|k| k.starts_with("generic")),
        "{forced:?}"
    );
}

#[test]
fn a_misspelt_kernel_choice_is_an_error() {
    let (code, out, err) = attention_json(Some("avx-512"));
    assert_eq!(code, 2, "{out}{err}");
    assert!(
        err.contains("RANKFORMER_KERNELS=\"avx-512\"") && err.contains("`generic`"),
        "{err}"
    );
    assert!(out.is_empty(), "{out}");
}
