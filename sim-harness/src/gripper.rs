//! A parallel gripper (0–80 mm, like the Franka Hand) that moves its fingers
//! toward the commanded width at a bounded speed.

/// Fully open width of the panda7 gripper, m.
pub const GRIPPER_MAX_WIDTH: f64 = 0.08;

#[derive(Debug, Clone)]
pub struct Gripper {
    width: f64,
    target: f64,
    speed: f64,
    max_speed: f64,
}

impl Gripper {
    pub fn new(max_speed_m_s: f64) -> Self {
        Self {
            width: GRIPPER_MAX_WIDTH,
            target: GRIPPER_MAX_WIDTH,
            speed: max_speed_m_s,
            max_speed: max_speed_m_s,
        }
    }

    pub fn width(&self) -> f64 {
        self.width
    }

    /// Sets a new target; width is clamped to 0..=80 mm (validation has
    /// already rejected values outside it) and the speed to the hardware max.
    pub fn command(&mut self, width: f64, speed: f64) {
        self.target = width.clamp(0.0, GRIPPER_MAX_WIDTH);
        self.speed = speed.clamp(0.0, self.max_speed);
    }

    pub fn step(&mut self, dt: f64) {
        let max_step = self.speed * dt;
        let e = self.target - self.width;
        self.width += e.clamp(-max_step, max_step);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moves_at_bounded_speed_and_stays_in_range() {
        let mut g = Gripper::new(0.05);
        g.command(0.0, 1.0); // asks for 1 m/s; the hardware does 0.05
        g.step(0.1);
        assert!((g.width() - 0.075).abs() < 1e-12);
        for _ in 0..100 {
            g.step(0.1);
        }
        assert_eq!(g.width(), 0.0);
        g.command(0.5, 0.05); // beyond 80 mm: clamped
        for _ in 0..100 {
            g.step(0.1);
        }
        assert_eq!(g.width(), GRIPPER_MAX_WIDTH);
    }
}
