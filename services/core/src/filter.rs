//! Small fixed-coefficient filters for per-joint signals, preallocated per channel.

use std::f64::consts::{PI, SQRT_2};

/// Second-order Butterworth low-pass (bilinear transform), one state per channel.
/// Chosen over a moving average because its lag is flat at low frequency and stated:
/// τ ≈ √2 / (2π f_c).
#[derive(Debug, Clone)]
pub struct LowPass2 {
    b: [f64; 3],
    a: [f64; 2],
    x1: Vec<f64>,
    x2: Vec<f64>,
    y1: Vec<f64>,
    y2: Vec<f64>,
    primed: bool,
    cutoff_hz: f64,
}

impl LowPass2 {
    /// `cutoff_hz` must be below the Nyquist frequency of `sample_hz`.
    pub fn butterworth(channels: usize, cutoff_hz: f64, sample_hz: f64) -> Result<Self, String> {
        if !(cutoff_hz > 0.0 && sample_hz > 0.0 && cutoff_hz < 0.5 * sample_hz) {
            return Err(format!("low-pass cutoff {cutoff_hz} Hz must be in (0, {}) for a {sample_hz} Hz stream", 0.5 * sample_hz));
        }
        let k = (PI * cutoff_hz / sample_hz).tan();
        let norm = 1.0 / (1.0 + SQRT_2 * k + k * k);
        let b0 = k * k * norm;
        Ok(LowPass2 {
            b: [b0, 2.0 * b0, b0],
            a: [2.0 * (k * k - 1.0) * norm, (1.0 - SQRT_2 * k + k * k) * norm],
            x1: vec![0.0; channels],
            x2: vec![0.0; channels],
            y1: vec![0.0; channels],
            y2: vec![0.0; channels],
            primed: false,
            cutoff_hz,
        })
    }

    /// Low-frequency group delay, s.
    pub fn lag(&self) -> f64 {
        SQRT_2 / (2.0 * PI * self.cutoff_hz)
    }

    pub fn cutoff_hz(&self) -> f64 {
        self.cutoff_hz
    }

    /// Filters one sample of every channel. The first sample primes the state at steady
    /// state, so a filter started mid-motion does not ring from zero.
    pub fn step(&mut self, x: &[f64], y: &mut [f64]) {
        if !self.primed {
            self.reset_to(x);
        }
        for i in 0..x.len().min(y.len()).min(self.x1.len()) {
            let out = self.b[0] * x[i] + self.b[1] * self.x1[i] + self.b[2] * self.x2[i] - self.a[0] * self.y1[i] - self.a[1] * self.y2[i];
            self.x2[i] = self.x1[i];
            self.x1[i] = x[i];
            self.y2[i] = self.y1[i];
            self.y1[i] = out;
            y[i] = out;
        }
    }

    /// Forgets the state; the next sample primes it again.
    pub fn clear(&mut self) {
        self.primed = false;
    }

    /// Sets one channel to the steady state of a constant input `v` (the others keep
    /// their state): a filter re-seeded mid-stream continues from `v` without a transient.
    pub fn reset_channel(&mut self, i: usize, v: f64) {
        if i < self.x1.len() {
            self.x1[i] = v;
            self.x2[i] = v;
            self.y1[i] = v;
            self.y2[i] = v;
        }
    }

    pub fn reset_to(&mut self, x: &[f64]) {
        let k = x.len().min(self.x1.len());
        for state in [&mut self.x1, &mut self.x2, &mut self.y1, &mut self.y2] {
            state[..k].copy_from_slice(&x[..k]);
        }
        self.primed = true;
    }
}

/// Running noise scale σ of zero-mean per-channel signals, robust to the occasional
/// real change riding on the noise: an exponential average of x² over `window_s`, each
/// sample clipped to ±`clip`·σ (Huber) once `min_samples` have been seen. Until then
/// (and right after `reset`) it is the plain mean of x², so the first estimate is
/// unbiased whatever the scale. Allocation-free after `new`.
#[derive(Debug, Clone)]
pub struct NoiseScale {
    var: Vec<f64>,
    count: Vec<u32>,
    window_s: f64,
    clip: f64,
    min_samples: u32,
}

impl NoiseScale {
    pub fn new(channels: usize, window_s: f64, clip: f64, min_samples: u32) -> Self {
        NoiseScale {
            var: vec![0.0; channels],
            count: vec![0; channels],
            window_s: window_s.max(f64::MIN_POSITIVE),
            clip,
            min_samples: min_samples.max(1),
        }
    }

    /// Adds one sample `x` of channel `i`, `dt` s after the previous one.
    pub fn update(&mut self, i: usize, x: f64, dt: f64) {
        if i >= self.var.len() || !x.is_finite() {
            return;
        }
        let n = self.count[i];
        let x = if n >= self.min_samples {
            let lim = self.clip * self.var[i].sqrt();
            x.clamp(-lim, lim)
        } else {
            x
        };
        let a = (dt.max(0.0) / self.window_s).max(1.0 / (n as f64 + 1.0)).min(1.0);
        self.var[i] += a * (x * x - self.var[i]);
        self.count[i] = n.saturating_add(1);
    }

    pub fn sigma(&self, i: usize) -> f64 {
        self.var.get(i).map_or(f64::NAN, |v| v.sqrt())
    }

    /// Enough samples for the scale to mean something.
    pub fn ready(&self, i: usize) -> bool {
        self.count.get(i).is_some_and(|&c| c >= self.min_samples)
    }

    pub fn reset(&mut self) {
        self.var.fill(0.0);
        self.count.fill(0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_dc_and_attenuates_above_cutoff() {
        let mut f = LowPass2::butterworth(1, 10.0, 1000.0).unwrap();
        let mut y = [0.0];
        for _ in 0..2000 {
            f.step(&[1.0], &mut y);
        }
        assert!((y[0] - 1.0).abs() < 1e-12);
        // 200 Hz sine: 2nd order, 20× above cutoff → about −52 dB.
        let mut f = LowPass2::butterworth(1, 10.0, 1000.0).unwrap();
        let mut peak: f64 = 0.0;
        for k in 0..4000 {
            let x = (2.0 * PI * 200.0 * k as f64 / 1000.0).sin();
            f.step(&[x], &mut y);
            if k > 2000 {
                peak = peak.max(y[0].abs());
            }
        }
        assert!(peak < 0.01, "peak {peak}");
    }

    #[test]
    fn rejects_cutoff_above_nyquist() {
        assert!(LowPass2::butterworth(1, 600.0, 1000.0).is_err());
    }

    #[test]
    fn lag_matches_ramp_delay() {
        // A ramp through the filter lags by the group delay.
        let fs = 1000.0;
        let mut f = LowPass2::butterworth(1, 20.0, fs).unwrap();
        let mut y = [0.0];
        let mut x = 0.0;
        for k in 0..5000 {
            x = k as f64 / fs;
            f.step(&[x], &mut y);
        }
        let measured = x - y[0];
        assert!((measured - f.lag()).abs() < 0.1 * f.lag(), "{measured} vs {}", f.lag());
    }

    #[test]
    fn reset_channel_seeds_one_channel_at_steady_state() {
        let mut f = LowPass2::butterworth(2, 20.0, 1000.0).unwrap();
        let mut y = [0.0; 2];
        for _ in 0..100 {
            f.step(&[1.0, 1.0], &mut y);
        }
        f.reset_channel(0, 5.0);
        f.step(&[5.0, 1.0], &mut y);
        assert!((y[0] - 5.0).abs() < 1e-12 && (y[1] - 1.0).abs() < 1e-6, "{y:?}");
    }

    /// Deterministic pseudo-Gaussian noise (sum of 12 uniforms, LCG).
    fn noise(seed: &mut u64) -> f64 {
        let mut s = 0.0;
        for _ in 0..12 {
            *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            s += (*seed >> 11) as f64 / (1u64 << 53) as f64;
        }
        s - 6.0
    }

    #[test]
    fn noise_scale_finds_sigma_and_ignores_a_step() {
        let mut s = NoiseScale::new(2, 1.0, 3.0, 20);
        let mut seed = 7;
        assert!(!s.ready(0));
        for k in 0..5000 {
            let x = 0.5 * noise(&mut seed);
            // Channel 1: the same noise plus a 20σ burst for 50 ms in the middle.
            let burst = if (2500..2550).contains(&k) { 10.0 } else { 0.0 };
            s.update(0, x, 1e-3);
            s.update(1, x + burst, 1e-3);
        }
        assert!(s.ready(0));
        assert!((s.sigma(0) - 0.5).abs() < 0.05, "{}", s.sigma(0));
        // The clipped burst moves the scale by a few percent, not by 20×.
        assert!((s.sigma(1) - 0.5).abs() < 0.08, "{}", s.sigma(1));
        // Starts unbiased: after 30 samples the plain mean of x².
        let mut s = NoiseScale::new(1, 1.0, 3.0, 20);
        for _ in 0..30 {
            s.update(0, 2.0, 1e-3);
        }
        assert!((s.sigma(0) - 2.0).abs() < 1e-9);
        s.reset();
        assert!(!s.ready(0));
    }
}
