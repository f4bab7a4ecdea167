use ndap_config::MppiConfig;
use ndap_models::dynamics::BatchDynamics;
use ndap_models::mppi::Mppi;
struct PointPush;
const REACH: f32 = 40.0;
fn point_push(s: &[f32; 5], a: &[f32; 2]) -> [f32; 5] {
    let (dx, dy) = (s[0] - a[0], s[1] - a[1]);
    let d = dx.hypot(dy);
    let (bx, by) = if d < REACH && d > 1e-6 { (a[0] + dx / d * REACH, a[1] + dy / d * REACH) } else { (s[0], s[1]) };
    [bx, by, s[2], a[0], a[1]]
}
impl BatchDynamics for PointPush {
    fn capacity(&self) -> usize { 4096 }
    fn step_batch(&mut self, states: &[[f32; 5]], actions: &[[f32; 2]], next: &mut [[f32; 5]]) {
        for i in 0..states.len() { next[i] = point_push(&states[i], &actions[i]); }
    }
}
#[test]
fn scratch() {
    let cfg = MppiConfig::default();
    let mut m = Mppi::new(&cfg, PointPush).unwrap();
    let target = [256.0, 256.0, std::f32::consts::FRAC_PI_4];
    let mut s = [180.0, 190.0, target[2], 120.0, 330.0];
    for t in 0..80 {
        let plan = m.replan(&s, &target).unwrap().to_vec();
        let a = plan[0];
        s = point_push(&s, &a);
        if t % 5 == 0 { println!("{t}: s {:?} plan0 {:?} plan_end {:?} stats {:?}", s, a, plan[11], m.stats()); }
    }
}
