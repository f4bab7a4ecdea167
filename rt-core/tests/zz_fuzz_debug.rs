#[path = "support/ruckig_check.rs"]
mod ruckig_check;
use rand::{Rng, SeedableRng};
#[test]
fn hunt() {
    let b = std::fs::read("/work/bin/fuzz/fail2.bin").unwrap(); let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for k in 27768..27769 { let _ = k;
        let _ = &mut rng;
        
        if let Err(e) = ruckig_check::check_shim::<2>(&mut ruckig_check::Units::new(&b), 3000) {
            println!("case {k}: {e}\nBYTES {:?}", b);
            std::fs::write("/work/bin/fuzz/fail2.bin", &b).unwrap();
            return;
        }
    }
    println!("none");
}
