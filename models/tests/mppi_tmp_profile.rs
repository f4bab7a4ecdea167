use ndap_config::MppiConfig;
use ndap_models::dynamics::*;
use ndap_models::mppi::Mppi;
use std::time::Instant;
struct Timed(DynamicsRuntime, f64);
impl BatchDynamics for Timed {
    fn capacity(&self) -> usize { self.0.capacity() }
    fn step_batch(&mut self, s: &[[f32; 5]], a: &[[f32; 2]], n: &mut [[f32; 5]]) {
        let t = Instant::now(); self.0.step_batch(s, a, n); self.1 += t.elapsed().as_secs_f64();
    }
}
#[test]
fn profile() {
    let norm = Normaliser { in_std: vec![100.0; 6], out_std: vec![1.0, 1.0, 0.01, 5.0, 5.0], ..Normaliser::identity() };
    let w = DynamicsWeights::random_init(&[256, 256], norm, 1);
    let cfg = MppiConfig::default();
    let mut m = Mppi::new(&cfg, Timed(DynamicsRuntime::new(&w, 256), 0.0)).unwrap();
    let s = [200.0, 300.0, 0.3, 150.0, 200.0];
    let target = [256.0, 256.0, 0.78];
    for rep in 0..4 {
        m.model_mut().1 = 0.0;
        let t = Instant::now();
        for _ in 0..50 { m.replan(&s, &target).unwrap(); }
        let total = t.elapsed().as_secs_f64() / 50.0 * 1e3;
        println!("rep {rep}: replan {total:.2} ms, of which model {:.2} ms", m.model().1 / 50.0 * 1e3);
    }
}
