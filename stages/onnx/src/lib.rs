//! The process's one ONNX Runtime environment (ort allows one per process), shared by every
//! model stackpick runs (the segmenter's network, the paper's CNN).
//!
//! The library (1.31, from the PyPI `onnxruntime` wheel) is looked for in, in order:
//! `ORT_DYLIB_PATH` (if set, nothing else); the path the build fetched it to
//! (`scripts/fetch-onnxruntime.sh`, run by this crate's build script); beside the executable;
//! `vendor/onnxruntime/lib` above the executable. A missing library is an error that says what
//! to do, never a panic.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

pub use ort;
use ort::environment::Environment;

/// File name of the ONNX Runtime library inside the wheel.
pub const ORT_LIB_FILE: &str = "libonnxruntime.so.1.31.1";

/// Where the library is looked for. `ORT_DYLIB_PATH`, when set, is the only place.
fn library_candidates() -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return vec![PathBuf::from(p)];
    }
    if let Some(p) = option_env!("STACKPICK_ORT_DYLIB") {
        out.push(PathBuf::from(p));
    }
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        out.push(dir.join(ORT_LIB_FILE));
        for d in dir.ancestors() {
            out.push(d.join("vendor/onnxruntime/lib").join(ORT_LIB_FILE));
        }
    }
    out.push(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../vendor/onnxruntime/lib")
            .join(ORT_LIB_FILE),
    );
    out
}

static ENVIRONMENT: OnceLock<Result<Environment, String>> = OnceLock::new();

/// The process's ONNX Runtime environment; the library is loaded on first use. Nothing else
/// of ort may be called before this succeeds. The error says where it looked and what to do.
pub fn environment() -> Result<&'static Environment, String> {
    ENVIRONMENT
        .get_or_init(|| {
            let searched = library_candidates();
            let Some(lib) = searched.iter().find(|p| p.is_file()) else {
                let list: Vec<String> = searched.iter().map(|p| p.display().to_string()).collect();
                return Err(format!(
                    "the ONNX Runtime library {ORT_LIB_FILE} was not found; run \
                     scripts/fetch-onnxruntime.sh (it takes it from the PyPI onnxruntime==1.31.1 \
                     wheel) or set ORT_DYLIB_PATH. Looked in: {}",
                    list.join(", ")
                ));
            };
            let builder = ort::init_from(lib).map_err(|e| match &e {
                ort::LoadDynamicError::Dlopen { error, .. } => {
                    match std::error::Error::source(error) {
                        Some(why) => format!("{e} ({why})"),
                        None => e.to_string(),
                    }
                }
                _ => e.to_string(),
            })?;
            builder
                .with_name("stackpick")
                .with_telemetry(false)
                .build()
                .map_err(|e| e.to_string())
        })
        .as_ref()
        .map_err(Clone::clone)
}

/// A committed model: `near_source` (the crate's own copy, when the sources are there), else
/// `rel` (a path from the repository root) in a folder above the executable, else
/// `near_source` (for the error that names it).
pub fn committed_model(near_source: PathBuf, rel: &str) -> PathBuf {
    if near_source.is_file() {
        return near_source;
    }
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        for d in dir.ancestors() {
            let p = d.join(rel);
            if p.is_file() {
                return p;
            }
        }
    }
    near_source
}

/// A session of the ONNX model at `path` (full graph optimisation, `threads` intra-op threads
/// that sleep between runs rather than spin, one inter-op thread); the error names the file.
///
/// Not spinning: ONNX Runtime's pool threads spin for a while after each run by default,
/// taking a core from whatever runs next on a 2-core machine — the twin's check after it,
/// the planner's rapier world, another stage's process. `bench twin --orders 30 --seed 31`
/// (2026-12-23, the two alternated twice in the same minutes): the check 79 / 85 ms p50 and
/// 136 / 120 ms p99 spinning, 59 / 61 and 78 / 96 ms not; `seg-eval --count 40` alone, 25 / 29
/// against 27 / 28 ms p50 (the same within the machine's noise).
pub fn session(path: &Path, threads: usize) -> Result<ort::session::Session, String> {
    use ort::session::builder::{GraphOptimizationLevel, SessionBuilder};
    let err = |e: String| format!("{}: {e}", path.display());
    let be = |e: ort::Error<SessionBuilder>| err(<ort::Error>::from(e).to_string());
    ort::session::Session::builder(environment()?)
        .map_err(|e| err(e.to_string()))?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(be)?
        .with_intra_threads(threads)
        .map_err(be)?
        .with_inter_threads(1)
        .map_err(be)?
        .with_intra_op_spinning(false)
        .map_err(be)?
        .commit_from_file(path)
        .map_err(|e| {
            err(format!(
                "cannot load the model ({e}): not a valid ONNX model"
            ))
        })
}
