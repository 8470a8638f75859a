//! The two ways of running nodes under the supervisor: a process each (iceoryx2) or a thread
//! each (crossbeam); and the entry points of a run over either.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use stackpick_schemas::events::StageId;

use super::build::{self, Setup};
use super::inproc::Hub;
use super::iox::{self, Iox};
use super::node::{Crash, drive, unix_ns};
use super::supervisor::{Nodes, RunOutcome, Supervisor};
use crate::live::RunConfig;

/// Nodes as processes: `stackpick stage NAME`.
pub struct Processes {
    exe: PathBuf,
    config: PathBuf,
    prefix: String,
    epoch_ns: u64,
    procs: BTreeMap<StageId, Child>,
}

impl Nodes for Processes {
    fn start(&mut self, id: StageId, crash: Option<u64>) -> Result<()> {
        let mut cmd = Command::new(&self.exe);
        cmd.arg("stage")
            .arg(id.as_str())
            .arg("--config")
            .arg(&self.config)
            .arg("--prefix")
            .arg(&self.prefix)
            .arg("--epoch-ns")
            .arg(self.epoch_ns.to_string());
        if let Some(order) = crash {
            cmd.arg("--crash-at-order").arg(order.to_string());
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting the {id} stage"))?;
        self.procs.insert(id, child);
        Ok(())
    }

    fn exited(&mut self) -> Option<(StageId, String)> {
        let (id, status) = self
            .procs
            .iter_mut()
            .find_map(|(id, c)| match c.try_wait() {
                Ok(Some(s)) => Some((*id, s.to_string())),
                _ => None,
            })?;
        self.procs.remove(&id);
        // What the dead process held in shared memory (its full buffers) must not hold a
        // publisher up.
        if let Err(e) = iox::clean_up_dead(&self.prefix) {
            tracing::warn!("{e:#}");
        }
        Some((id, status))
    }

    fn stop(&mut self, id: StageId) {
        let Some(c) = self.procs.remove(&id) else {
            return;
        };
        terminate(&mut [c]);
        if let Err(e) = iox::clean_up_dead(&self.prefix) {
            tracing::warn!("{e:#}");
        }
    }

    fn stop_all(&mut self) {
        let mut all: Vec<Child> = std::mem::take(&mut self.procs).into_values().collect();
        terminate(&mut all);
    }
}

/// SIGTERM to each child, then up to 5 s together for them to exit; whoever is still there
/// is killed.
fn terminate(children: &mut [Child]) {
    for c in children.iter() {
        if let Ok(pid) = i32::try_from(c.id()) {
            #[allow(unsafe_code)]
            // SAFETY: kill(2) with a child's pid and SIGTERM touches no memory of ours.
            unsafe {
                libc::kill(pid, libc::SIGTERM);
            }
        }
    }
    let t = Instant::now();
    for c in children.iter_mut() {
        while t.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = c.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = c.kill();
        let _ = c.wait();
    }
}

/// Nodes as threads of this process.
pub struct Threads {
    hub: Hub,
    setup: Setup,
    threads: BTreeMap<StageId, (JoinHandle<Result<()>>, Arc<AtomicBool>)>,
}

impl Nodes for Threads {
    fn start(&mut self, id: StageId, crash: Option<u64>) -> Result<()> {
        let (bus, stop) = self.hub.node();
        let mut s = self.setup.clone();
        s.crash = crash.map(|o| (id, o));
        let h = std::thread::Builder::new()
            .name(id.as_str().to_owned())
            .spawn(move || {
                let mut node = build::node(id, &s, &bus)?;
                drive(node.as_mut(), &bus)
            })
            .with_context(|| format!("starting the {id} thread"))?;
        self.threads.insert(id, (h, stop));
        Ok(())
    }

    fn exited(&mut self) -> Option<(StageId, String)> {
        let id = *self.threads.iter().find(|(_, (h, _))| h.is_finished())?.0;
        let (h, _) = self.threads.remove(&id)?;
        let status = match h.join() {
            Ok(Ok(())) => "exited".to_owned(),
            Ok(Err(e)) => {
                if !e.is::<Crash>() {
                    tracing::error!("the {id} stage: {e:#}");
                }
                format!("{e:#}")
            }
            Err(_) => "panicked".to_owned(),
        };
        Some((id, status))
    }

    fn stop(&mut self, id: StageId) {
        let Some((h, stop)) = self.threads.remove(&id) else {
            return;
        };
        // Its wait looks at the flag at least every IDLE.
        stop.store(true, Ordering::SeqCst);
        match h.join() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => tracing::warn!("the {id} stage stopped with: {e:#}"),
            Err(_) => tracing::warn!("the {id} stage panicked"),
        }
    }

    fn stop_all(&mut self) {
        for (_, stop) in self.threads.values() {
            stop.store(true, Ordering::SeqCst);
        }
        self.hub.stop_all();
        for (id, (h, _)) in std::mem::take(&mut self.threads) {
            match h.join() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => tracing::warn!("the {id} stage stopped with: {e:#}"),
                Err(_) => tracing::warn!("the {id} stage panicked"),
            }
        }
    }
}

/// Runs `cfg`'s orders with a thread per node over crossbeam.
pub fn run_in_process(
    cfg: &RunConfig,
    record: &Path,
    crash: Option<(StageId, u64)>,
) -> Result<RunOutcome> {
    let s = Setup::new(cfg.clone(), unix_ns(), None)?;
    let hub = Hub::default();
    let (bus, _stop) = hub.node();
    let nodes = Threads {
        hub: hub.clone(),
        setup: s.clone(),
        threads: BTreeMap::new(),
    };
    Supervisor::new(&bus, nodes, &s, record)?.run(&cfg.orders, crash)
}

/// Runs the orders of `cfg` (read from `config_path`) with a process per node over iceoryx2.
pub fn run_processes(
    config_path: &Path,
    cfg: &RunConfig,
    record: &Path,
    crash: Option<(StageId, u64)>,
) -> Result<RunOutcome> {
    let epoch_ns = unix_ns();
    let s = Setup::new(cfg.clone(), epoch_ns, None)?;
    let prefix = format!("sp{}_{}_", std::process::id(), epoch_ns % 1_000_000);
    let bus = Iox::open(&prefix, StageId::Pipeline)?;
    let nodes = Processes {
        exe: std::env::current_exe().context("finding the stackpick executable")?,
        config: config_path.to_path_buf(),
        prefix,
        epoch_ns,
        procs: BTreeMap::new(),
    };
    Supervisor::new(&bus, nodes, &s, record)?.run(&cfg.orders, crash)
}

/// Arguments of a node process.
#[derive(Debug, Clone, clap::Args)]
pub struct StageArgs {
    /// capture, segment, complement, classify, plan or execute.
    pub name: String,
    #[arg(long)]
    pub config: PathBuf,
    /// iceoryx2 prefix of the run (its services are invisible to other runs).
    #[arg(long)]
    pub prefix: String,
    /// Start of the run (ns since the UNIX epoch), for the events' stamps.
    #[arg(long)]
    pub epoch_ns: u64,
    /// Fault injection for tests: abort when the input for this order arrives.
    #[arg(long)]
    pub crash_at_order: Option<u64>,
}

/// One node process: builds its own stage only and drives it until SIGINT / SIGTERM.
pub fn run_stage(a: StageArgs) -> Result<()> {
    let id = build::stage_id(&a.name)?;
    let cfg = RunConfig::read(&a.config)?;
    let s = Setup::new(cfg, a.epoch_ns, a.crash_at_order.map(|o| (id, o)))?;
    let bus = Iox::open(&a.prefix, id)?;
    let mut node = build::node(id, &s, &bus)?;
    match drive(node.as_mut(), &bus) {
        Err(e) if e.is::<Crash>() => {
            eprintln!("the {id} stage: {e}");
            std::process::abort()
        }
        r => r,
    }
}
