//! `stackpick bench ipc` (one frame hop between two processes: iceoryx2 against a Unix
//! socket, in the same run) and `stackpick bench pipeline` (frame-to-plan latency over the
//! stage processes, and replay speed).

use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use serde_json::json;
use stackpick_schemas::events::{Body, Order};
use stackpick_schemas::msg::MsgHeader;

use super::print_json;
use crate::flow::iox::{node, slices};

/// CLOCK_MONOTONIC in ns: one clock for every process of the machine.
pub fn mono_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    #[allow(unsafe_code)]
    // SAFETY: `ts` is a valid, writable timespec for the call's duration.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// The receiving side of `bench ipc` (a hidden subcommand run as a child process).
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    /// iceoryx2 or socket.
    pub mode: String,
    #[arg(long)]
    pub prefix: String,
    #[arg(long)]
    pub count: usize,
    #[arg(long)]
    pub socket: Option<PathBuf>,
}

pub fn peer(a: PeerArgs) -> Result<()> {
    let (w, h) = (1280usize, 720usize);
    let n = w * h * 3;
    let mut lat = Vec::with_capacity(a.count);
    match a.mode.as_str() {
        "iceoryx2" => {
            let node = node(&a.prefix)?;
            let sub = slices::<MsgHeader>(&node, "bench", 2)?
                .subscriber_builder()
                .create()
                .map_err(|e| anyhow!("{e:?}"))?;
            println!("ready");
            std::io::stdout().flush()?;
            let t = Instant::now();
            while lat.len() < a.count && t.elapsed() < Duration::from_secs(60) {
                if let Some(s) = sub.receive().map_err(|e| anyhow!("{e:?}"))? {
                    let now = mono_ns();
                    let sent = s.user_header().stamp_ns;
                    // Touch the frame (first and last byte) as a consumer would.
                    let p = s.payload();
                    std::hint::black_box((p[0], p[p.len() - 1]));
                    lat.push((now - sent) as f64 / 1e3);
                } else {
                    std::hint::spin_loop();
                }
            }
        }
        "socket" => {
            let path = a.socket.context("--socket")?;
            let mut s = UnixStream::connect(&path)?;
            println!("ready");
            std::io::stdout().flush()?;
            let mut buf = vec![0u8; 8 + n];
            for _ in 0..a.count {
                s.read_exact(&mut buf)?;
                let now = mono_ns();
                let sent = u64::from_le_bytes(buf[..8].try_into().expect("8 bytes"));
                lat.push((now - sent) as f64 / 1e3);
            }
        }
        other => anyhow::bail!("unknown mode {other}"),
    }
    println!("{}", serde_json::to_string(&lat)?);
    Ok(())
}

fn spawn_peer(
    mode: &str,
    prefix: &str,
    count: usize,
    socket: Option<&PathBuf>,
) -> Result<std::process::Child> {
    let mut c = Command::new(std::env::current_exe()?);
    c.args([
        "bench-peer",
        mode,
        "--prefix",
        prefix,
        "--count",
        &count.to_string(),
    ]);
    if let Some(s) = socket {
        c.arg("--socket").arg(s);
    }
    Ok(c.stdout(Stdio::piped()).spawn()?)
}

fn read_line(child: &mut std::process::Child) -> Result<String> {
    let out = child.stdout.as_mut().context("peer stdout")?;
    let mut line = Vec::new();
    let mut b = [0u8; 1];
    loop {
        if out.read(&mut b)? == 0 {
            break;
        }
        if b[0] == b'\n' {
            break;
        }
        line.push(b[0]);
    }
    Ok(String::from_utf8(line)?)
}

fn finish(mut child: std::process::Child) -> Result<Vec<f64>> {
    let mut rest = String::new();
    child
        .stdout
        .as_mut()
        .context("peer stdout")?
        .read_to_string(&mut rest)?;
    child.wait()?;
    let mut v: Vec<f64> = serde_json::from_str(rest.trim())?;
    v.sort_by(f64::total_cmp);
    Ok(v)
}

pub fn ipc(frames: usize, json_out: bool) -> Result<()> {
    let (w, h) = (1280u32, 720u32);
    let n = (w * h * 3) as usize;
    let frame: Vec<u8> = (0..n).map(|i| (i % 251) as u8).collect();
    let gap = Duration::from_millis(3);
    // iceoryx2: the frame is written into the loaned sample (as the capture stage renders
    // into it), then sent; the hop is send → the peer has it.
    let prefix = format!("spb{}_", std::process::id());
    let node = node(&prefix)?;
    let publ = slices::<MsgHeader>(&node, "bench", 2)?
        .publisher_builder()
        .initial_max_slice_len(n)
        .create()
        .map_err(|e| anyhow!("{e:?}"))?;
    let mut child = spawn_peer("iceoryx2", &prefix, frames, None)?;
    anyhow::ensure!(
        read_line(&mut child)? == "ready",
        "the iceoryx2 peer did not start"
    );
    std::thread::sleep(Duration::from_millis(200));
    for _ in 0..frames {
        let s = publ.loan_slice_uninit(n).map_err(|e| anyhow!("{e:?}"))?;
        let mut s = s.write_from_slice(&frame);
        *s.user_header_mut() = MsgHeader {
            stamp_ns: mono_ns(),
            ..Default::default()
        };
        s.send().map_err(|e| anyhow!("{e:?}"))?;
        std::thread::sleep(gap);
    }
    let iox = finish(child)?;
    // Unix socket: the same bytes written to a stream and read whole by the peer.
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("bench.sock");
    let listener = UnixListener::bind(&path)?;
    let mut child = spawn_peer("socket", &prefix, frames, Some(&path))?;
    let (mut conn, _) = listener.accept()?;
    anyhow::ensure!(
        read_line(&mut child)? == "ready",
        "the socket peer did not start"
    );
    let mut buf = vec![0u8; 8 + n];
    buf[8..].copy_from_slice(&frame);
    for _ in 0..frames {
        buf[..8].copy_from_slice(&mono_ns().to_le_bytes());
        conn.write_all(&buf)?;
        std::thread::sleep(gap);
    }
    let sock = finish(child)?;
    let out = json!({
        "frame": {"width": w, "height": h, "bytes": n},
        "frames": frames,
        "iceoryx2_us": {"p50": pct(&iox, 0.5), "p99": pct(&iox, 0.99), "max": iox.last()},
        "unix_socket_us": {"p50": pct(&sock, 0.5), "p99": pct(&sock, 0.99), "max": sock.last()},
        "ratio_p50": pct(&sock, 0.5) / pct(&iox, 0.5),
        "received": {"iceoryx2": iox.len(), "unix_socket": sock.len()},
    });
    if json_out {
        print_json(&out);
    } else {
        println!(
            "1280×720 RGB frame, {frames} hops: iceoryx2 p50 {:.1} µs p99 {:.1} µs; Unix socket p50 {:.0} µs p99 {:.0} µs ({:.0}× at p50)",
            pct(&iox, 0.5),
            pct(&iox, 0.99),
            pct(&sock, 0.5),
            pct(&sock, 0.99),
            pct(&sock, 0.5) / pct(&iox, 0.5)
        );
    }
    Ok(())
}

/// Frame-to-plan latency over the stage processes, and replay speed of what they recorded.
pub fn pipeline(
    walls: u64,
    seed: u64,
    robot_speed: Option<f64>,
    segmenter: &str,
    json_out: bool,
) -> Result<()> {
    use crate::live::RunConfig;
    let dir = tempfile::tempdir()?;
    let mut f2p = Vec::new();
    let (mut recorded_s, mut replay_s, mut physical_s) = (0.0, 0.0, 0.0);
    let pb = crate::output::progress(walls, "walls");
    for k in 0..walls {
        let mut c = RunConfig::generated(seed, k, dir.path().join(format!("w{k}.mcap")));
        c.stages.segmenter = segmenter.to_owned();
        if let Some(speed) = robot_speed {
            c.robot.timed = true;
            c.robot.speed = speed;
        }
        c.check()?;
        let scene = c.scene()?;
        let top = RunConfig::top_box(&scene);
        let mut t = scene.targets.clone();
        t.truncate(2);
        t.retain(|x| *x != top);
        c.orders.push(Order {
            id: 1,
            targets: vec![top],
            pixels: vec![],
        });
        if !t.is_empty() {
            c.orders.push(Order {
                id: 2,
                targets: t,
                pixels: vec![],
            });
        }
        let cfg_path = dir.path().join(format!("w{k}.toml"));
        std::fs::write(&cfg_path, c.to_toml()?)?;
        let r = crate::flow::nodes::run_processes(&cfg_path, &c, &c.record.path, None)?;
        let rec = crate::live::record::read(&r.recording)?;
        for o in [1u64, 2] {
            let stamp = |pred: fn(&Body) -> bool| {
                rec.events
                    .iter()
                    .filter(|e| e.meta.order == o && pred(&e.body))
                    .map(|e| e.meta.stamp_ns)
                    .max()
            };
            if let (Some(a), Some(b)) = (
                stamp(|b| matches!(b, Body::FrameCaptured { .. })),
                stamp(|b| matches!(b, Body::Planned { .. })),
            ) {
                f2p.push((b.saturating_sub(a)) as f64 / 1e6);
            }
        }
        // Replay in process, against the recording's own span.
        let t = Instant::now();
        let settings = crate::live::replay::decision_settings(&rec, None, None)?;
        let report = crate::live::replay::replay(&rec, &settings)?;
        anyhow::ensure!(report.diffs.is_empty(), "wall {k}: replay differs");
        replay_s += t.elapsed().as_secs_f64();
        // What the same orders take at a real rack (10 s per pick, 10 + 10 s per set-aside and
        // its return).
        for o in crate::flow::state::RunState::fold(&rec.events).orders() {
            physical_s += 10.0 * o.picked.len() as f64 + 20.0 * o.set_aside.len() as f64;
        }
        let first = rec
            .events
            .iter()
            .map(|e| e.meta.stamp_ns)
            .min()
            .unwrap_or(0);
        let last = rec
            .events
            .iter()
            .map(|e| e.meta.stamp_ns)
            .max()
            .unwrap_or(0);
        recorded_s += (last - first) as f64 / 1e9;
        pb.inc(1);
    }
    pb.finish_and_clear();
    f2p.sort_by(f64::total_cmp);
    let out = json!({
        "walls": walls, "seed": seed, "orders": f2p.len(),
        "frame_to_plan_ms": {"p50": pct(&f2p, 0.5), "p99": pct(&f2p, 0.99), "max": f2p.last()},
        "recorded_s": recorded_s, "replay_s": replay_s,
        "replay_speed_vs_recording": recorded_s / replay_s,
        "robot_time_s": physical_s,
        "replay_speed_vs_robot_time": physical_s / replay_s,
        "camera": "1280x720", "transport": "iceoryx2 processes", "segmenter": segmenter,
        "robot": match robot_speed {
            Some(s) => format!("timed: 10 s a motion / {s}"),
            None => "instant".into(),
        },
    });
    if json_out {
        print_json(&out);
    } else {
        println!(
            "{} orders on {walls} walls ({} robot): frame-to-plan p50 {:.1} ms, p99 {:.1} ms; recorded {recorded_s:.1} s, replayed in {replay_s:.2} s: {:.1}× the recording's span, {:.0}× the robot time of its orders",
            f2p.len(),
            match robot_speed {
                Some(s) => format!("timed ÷{s}"),
                None => "instant".into(),
            },
            pct(&f2p, 0.5),
            pct(&f2p, 0.99),
            recorded_s / replay_s,
            physical_s / replay_s
        );
    }
    Ok(())
}
