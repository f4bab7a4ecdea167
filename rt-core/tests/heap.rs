//! The malloc recipe (`ndap_rt::heap`) makes later allocations free of
//! page faults and mappings: what keeps ndap-sim's RSS flat through a soak.
//! One test in its own binary, because page faults are counted per process.

use ndap_rt::heap::{configure_malloc, mapping_count};

fn minor_faults() -> i64 {
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: getrusage writes into the struct we own.
    assert_eq!(unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) }, 0);
    usage.ru_minflt
}

/// Allocates and touches blocks from 64 B to 1 MiB (the largest would get
/// a mapping of its own under glibc's defaults), `rounds` times, freeing
/// each round.
fn churn(rounds: usize) {
    for _ in 0..rounds {
        let blocks: Vec<Vec<u8>> = (6..=20).map(|bits| vec![1u8; 1 << bits]).collect();
        std::hint::black_box(&blocks);
    }
}

#[test]
fn after_the_recipe_allocations_take_no_page_faults_and_map_nothing() {
    let problems = configure_malloc(8 << 20);
    assert!(problems.is_empty(), "{problems:?}");
    churn(1); // the churn's own code and stack pages
    let (faults, maps) = (minor_faults(), mapping_count().unwrap());
    churn(50);
    assert_eq!(minor_faults() - faults, 0, "page faults during the churn");
    assert_eq!(mapping_count().unwrap(), maps, "mappings changed");
}
