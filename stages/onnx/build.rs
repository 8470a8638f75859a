//! Fetches the ONNX Runtime library (from the PyPI `onnxruntime` wheel, through
//! `scripts/fetch-onnxruntime.sh`) into `vendor/onnxruntime/lib` if it is not there yet, and
//! tells the crate where it is. Set STACKPICK_SKIP_ORT_FETCH=1 to skip; the CNN then reports
//! at run time how to get the library.

use std::path::PathBuf;
use std::process::Command;

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let root = manifest.join("../..");
    let script = root.join("scripts/fetch-onnxruntime.sh");
    let dest = root.join("vendor/onnxruntime/lib");
    let lib = dest.join("libonnxruntime.so.1.31.1");
    println!("cargo:rerun-if-changed={}", script.display());
    println!("cargo:rerun-if-changed={}", lib.display());
    println!("cargo:rerun-if-env-changed=STACKPICK_SKIP_ORT_FETCH");
    if std::env::var_os("STACKPICK_SKIP_ORT_FETCH").is_none() && !lib.is_file() {
        match Command::new("bash").arg(&script).arg(&dest).status() {
            Ok(s) if s.success() => {}
            Ok(s) => println!(
                "cargo:warning=fetching ONNX Runtime failed ({s}); the CNN assessor will say how to get it"
            ),
            Err(e) => println!("cargo:warning=cannot run {}: {e}", script.display()),
        }
    }
    if let Ok(abs) = lib.canonicalize() {
        println!("cargo:rustc-env=STACKPICK_ORT_DYLIB={}", abs.display());
    }
}
