//! Development probe: per-step motion of each label run (for choosing when a label is decided).
use stackpick_twin::{PhysicsConfig, Twin, generate_scene, generate_skyline};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let which = args[1].as_str();
    let seed: u64 = args[2].parse().unwrap();
    let count: u64 = args[3].parse().unwrap();
    let cfg = PhysicsConfig::default();
    for i in 0..count {
        let scene = if which == "skyline" {
            generate_skyline(seed, i)
        } else {
            generate_scene(seed, i, &[1, 2, 3, 4], &cfg)
        };
        let mut twin = Twin::new(&scene, &cfg);
        let spawn = twin.poses();
        let mut rows = Vec::new();
        let judge = |twin: &Twin, refp: &[(u32, stackpick_twin::physics::BoxPose)]| {
            let m = twin.motions_since(refp);
            let d = m.iter().map(|m| m.displacement_m).fold(0.0, f64::max);
            let r = m.iter().map(|m| m.rotation_deg).fold(0.0, f64::max);
            (d, r)
        };
        for _ in 0..30 {
            twin.simulate(cfg.dt);
            let (d, r) = judge(&twin, &spawn);
            let (v, w) = twin.max_speeds();
            rows.push([d, r, v, w]);
        }
        let settled = twin.poses();
        twin.remove(&scene.targets);
        for _ in 0..120 {
            twin.simulate(cfg.dt);
            let (d, r) = judge(&twin, &settled);
            let (v, w) = twin.max_speeds();
            rows.push([d, r, v, w]);
        }
        println!(
            "{}",
            serde_json::json!({"id": scene.id, "boxes": scene.boxes.len(), "rows": rows})
        );
    }
}
