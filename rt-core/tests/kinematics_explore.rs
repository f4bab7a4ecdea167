use ndap_rt::kinematics::panda7::*;
use ndap_rt::kinematics::limits::*;

fn centre_ready(mount: &Panda7Mount) -> [f64; 7] {
    let mut cfg = Panda7IkConfig::default();
    cfg.posture_gain = 0.0;
    cfg.max_iters = 500;
    let mut ik = Panda7Ik::new(*mount, cfg);
    let mut out = [0.0; 7];
    let r = ik.solve(&mount.q_ready, mount.table.centre(), &mut out);
    assert!(r.converged, "{r:?}");
    out
}

fn margin(q: &[f64; 7]) -> (f64, usize) {
    let mut m = f64::INFINITY;
    let mut k = 0;
    for i in 0..7 {
        let mi = (q[i] - PANDA7_Q_MIN[i]).min(PANDA7_Q_MAX[i] - q[i]);
        if mi < m { m = mi; k = i; }
    }
    (m, k)
}

fn manip(q: &[f64; 7]) -> f64 {
    let j = jacobian(q);
    let mut jt = nalgebra::SMatrix::<f64, 5, 7>::zeros();
    for c in 0..7 { for r in 0..3 { jt[(r,c)] = j[(r,c)]; } jt[(3,c)] = 0.19*j[(3,c)]; jt[(4,c)] = 0.19*j[(4,c)]; }
    (jt * jt.transpose()).determinant().sqrt()
}

#[test]
fn explore() {
    for &d in &[0.12, 0.15] {
        for &zb in &[-0.28, -0.30, -0.32, -0.35] {
          for &ph in &[0.0, 0.01, 0.05, 0.10] {
            let mut mount = Panda7Mount::default().with_pusher_height_m(ph);
            mount.base_xyz_table_m = [0.256, -d, zb];
            mount.q_ready = [0.0, -0.35, 0.0, -2.3, 0.0, 1.95, std::f64::consts::FRAC_PI_4];
            let mut cfg = Panda7IkConfig::default(); cfg.posture_gain = 0.0; cfg.max_iters = 500; cfg.manipulability_threshold = 1e-4;
            let mut ik0 = Panda7Ik::new(mount, cfg);
            let mut qr = [0.0;7];
            let r = ik0.solve(&mount.q_ready, mount.table.centre(), &mut qr);
            if !r.converged { println!("d={d} zb={zb}: centre fails {r:?}"); continue; }
            if ph == 0.01 { mount.q_ready = qr; } else { mount.q_ready = qr; }
            let mut c = Panda7IkConfig::default(); c.max_iters = 200; c.manipulability_threshold = 1e-4;
            let mut ik = Panda7Ik::new(mount, c);
            let n = 17;
            let (mut worst_m, mut worst_j, mut wmanip, mut maxit, mut fails) = (f64::INFINITY, 0, f64::INFINITY, 0, 0);
            let mut worst_xy = [0.0;2]; let mut fail_xy = vec![];
            for a in 0..n { for b in 0..n {
                let xy = [0.512 * a as f64 / (n-1) as f64, 0.512 * b as f64 / (n-1) as f64];
                let mut out = [0.0;7];
                let r = ik.solve(&mount.q_ready, xy, &mut out);
                if !r.converged { fails += 1; fail_xy.push((xy, r.pos_err_m, r.joints_at_limit)); continue; }
                maxit = maxit.max(r.iterations);
                let (m, k) = margin(&out);
                if m < worst_m { worst_m = m; worst_j = k; worst_xy = xy; }
                wmanip = wmanip.min(manip(&out));
            }}
            println!("d={d:.2} zb={zb:.2} ph={ph:.2}: ready={:?} fails={fails} margin={worst_m:.3} (J{} at {worst_xy:?}) manip={wmanip:.2e} maxit={maxit} {:?}",
                qr.map(|v| (v*1000.0).round()/1000.0), worst_j+1, fail_xy.get(0));
          }
        }
    }
}

#[test]
fn ready_precise() {
    let mut mount = Panda7Mount::default();
    mount.base_xyz_table_m = [0.256, -0.12, -0.32];
    let mut cfg = Panda7IkConfig::default(); cfg.posture_gain = 0.0; cfg.max_iters = 500; cfg.pos_tol_m = 1e-12; cfg.tilt_tol_rad = 1e-12; cfg.min_iters = 50;
    let mut ik0 = Panda7Ik::new(mount, cfg);
    let mut qr = [0.0;7];
    let r = ik0.solve(&mount.q_ready, mount.table.centre(), &mut qr);
    println!("READY {r:?} {:?}", qr);
}
