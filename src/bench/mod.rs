//! Every `towline bench` figure, one module per hot path: the world's
//! stepping, the learner, the ONNX actor's inference, the service over real
//! sockets, the real (zenoh) path, and the centralized planner's time. Each
//! returns rows that `towline bench` prints as a table and writes as JSON.

pub mod inference;
pub mod learner;
pub mod mocap;
pub mod planning_time;
pub mod service;
pub mod world;

/// The `q`-quantile of `v` (0 = smallest, 1 = largest, by rank; sorts `v`);
/// NaN for no values.
pub fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n => v[((n - 1) as f64 * q.clamp(0.0, 1.0)) as usize],
    }
}

/// The median of `v` (the upper one of an even count); NaN for no values.
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_by_rank() {
        let mut v = vec![5.0, 1.0, 4.0, 2.0, 3.0];
        assert_eq!(quantile(&mut v, 0.0), 1.0);
        assert_eq!(quantile(&mut v, 0.5), 3.0);
        assert_eq!(quantile(&mut v, 0.99), 4.0);
        assert_eq!(quantile(&mut v, 1.0), 5.0);
        assert!(quantile(&mut [], 0.5).is_nan());
        assert_eq!(median(vec![4.0, 1.0, 3.0, 2.0]), 3.0);
        assert!(median(Vec::new()).is_nan());
    }
}
