//! Thinning long series for plotting without hiding their extremes.

/// Most points a plotted series keeps (about four per pixel column).
pub(crate) const MAX_POINTS: usize = 4000;

/// `(x, y)` pairs of the finite samples of `y` against `x`, at most
/// `max_points` of them: short series whole, long ones as the minimum and
/// maximum of each of `max_points / 2` equal buckets, in time order, so a
/// chattering signal still shows its full band.
pub(crate) fn envelope(x: &[f64], y: &[f64], max_points: usize) -> Vec<(f64, f64)> {
    let n = x.len().min(y.len());
    let finite = |k: usize| x[k].is_finite() && y[k].is_finite();
    let buckets = (max_points / 2).max(1);
    if n <= max_points {
        return (0..n)
            .filter(|&k| finite(k))
            .map(|k| (x[k], y[k]))
            .collect();
    }
    let size = n.div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets);
    for start in (0..n).step_by(size) {
        let end = (start + size).min(n);
        let mut lo: Option<usize> = None;
        let mut hi: Option<usize> = None;
        for k in (start..end).filter(|&k| finite(k)) {
            if lo.is_none_or(|l| y[k] < y[l]) {
                lo = Some(k);
            }
            if hi.is_none_or(|h| y[k] > y[h]) {
                hi = Some(k);
            }
        }
        match (lo, hi) {
            (Some(l), Some(h)) if l == h => out.push((x[l], y[l])),
            (Some(l), Some(h)) => {
                let (a, b) = if l < h { (l, h) } else { (h, l) };
                out.push((x[a], y[a]));
                out.push((x[b], y[b]));
            }
            _ => {}
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_series_pass_whole_without_non_finite_samples() {
        let x = [0.0, 1.0, 2.0];
        let y = [1.0, f64::NAN, 3.0];
        assert_eq!(envelope(&x, &y, 10), vec![(0.0, 1.0), (2.0, 3.0)]);
    }

    #[test]
    fn long_chattering_series_keeps_its_band_and_limit() {
        let x: Vec<f64> = (0..60_000).map(f64::from).collect();
        let y: Vec<f64> = (0..60_000)
            .map(|k| if k % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let e = envelope(&x, &y, MAX_POINTS);
        assert!(e.len() <= MAX_POINTS);
        assert!(e.iter().any(|p| p.1 == 1.0) && e.iter().any(|p| p.1 == -1.0));
        assert!(e.windows(2).all(|w| w[0].0 < w[1].0), "time order");
    }
}
