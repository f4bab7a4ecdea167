use ndap_config::{Config, SHIPPED_GANTRY2_TOML};
use ndap_rt::task::Pose2;
use ndap_rt::task::pusht::{corners8, distance_to_block, PUSHER_RADIUS};
use ndap_sim::expert::closed_loop::GantryLoop;
use ndap_sim::expert::{Expert, ExpertParams};
use ndap_sim::physics::PhysicsParams;
use rand::{Rng, SeedableRng};
fn main() {
    let c = Config::from_toml_str(SHIPPED_GANTRY2_TOML, "x").unwrap();
    let mut lp = GantryLoop::new(&c).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let n: usize = std::env::args().nth(1).map(|v| v.parse().unwrap()).unwrap_or(50);
    let (mut ok, mut tot, mut t) = (0, 0, 0.0);
    while tot < n {
        let b = Pose2::new(rng.random_range(0.02..0.49), rng.random_range(0.02..0.49), rng.random_range(-3.14..3.14));
        let k = corners8(&b);
        let m = k.iter().flat_map(|p| [p[0], p[1], 0.511 - p[0], 0.511 - p[1]]).fold(1.0, f64::min);
        if m < 0.010 { continue; }
        let p = loop { let p = [rng.random_range(0.05..0.45), rng.random_range(0.05..0.45)]; if distance_to_block(&b, p) > PUSHER_RADIUS + 0.005 { break p; } };
        let mut e = Expert::new(ExpertParams::default(), &PhysicsParams::default(), tot as u64);
        let o = lp.run_from(&mut e, b, p, false).unwrap();
        tot += 1;
        if o.success { ok += 1; t += o.time; } else { println!("fail {tot}: block ({:.1},{:.1},{:.1}) pusher ({:.1},{:.1}) cov {:.3}", b.x*1e3, b.y*1e3, b.theta.to_degrees(), p[0]*1e3, p[1]*1e3, o.final_coverage); }
    }
    println!("{ok}/{tot}, mean time {:.2}", t / ok as f64);
}
