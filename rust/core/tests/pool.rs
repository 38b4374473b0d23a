use d4rt_geometry::pool;

#[test]
fn thread_counts_are_bounded_by_four_per_cpu() {
    let cpus = std::thread::available_parallelism().unwrap().get();
    assert_eq!(pool::max_threads(), 4 * cpus);
    assert_eq!(
        pool::set_num_threads(4 * cpus + 1).unwrap_err(),
        format!(
            "n must be <= {} (4 × the {cpus} CPUs of this machine), got {}",
            4 * cpus,
            4 * cpus + 1
        )
    );
    assert!(pool::set_num_threads(0).is_err());
    pool::set_num_threads(4 * cpus).unwrap();
    assert_eq!(pool::num_threads(), 4 * cpus);
}
