#[path = "dynamics_common/mod.rs"]
mod common;
use ndap_models::dynamics::*;
use std::time::Instant;
#[test]
fn scratch() {
    let t = Instant::now();
    let data = common::collect(1, 80, 100);
    let (mut contact, mut moved, mut n) = (0, 0, 0);
    for ep in &data.episodes {
        for t in 0..ep.actions.len() {
            n += 1;
            if common::gap_mm(&ep.states[t+1]) < 0.5 { contact += 1; }
            let a = ep.states[t]; let b = ep.states[t+1];
            if (a[0]-b[0]).hypot(a[1]-b[1]) > 0.5 || (a[2]-b[2]).abs() > 0.01 { moved += 1; }
        }
    }
    println!("collect {:?}: contact {:.2} moved {:.2}", t.elapsed(), contact as f64 / n as f64, moved as f64 / n as f64);
    let (train, held) = { let mut d = data.clone(); let h = d.episodes.split_off(70); (d, ndap_models::data::TrajectorySet { meta: data.meta.clone(), episodes: h }) };
    for (h, steps, l, lr) in [(128usize, 1500usize, 5usize, 3e-3), (64, 600, 5, 3e-3)] {
    let opts = TrainOptions { hidden: vec![h, h], steps, batch: 64, rollout_steps: l, lr, pusher_weight: 1.0, ..Default::default() };
    let t = Instant::now();
    let (w, s) = train_dynamics(&opts, &train, false).unwrap();
    println!("h {h} steps {steps} L {l} lr {lr} train {:?}: {:?}", t.elapsed(), s);
    let r = evaluate(&w, &held);
    r.print_table();
    }
}
