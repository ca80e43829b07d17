//! The observer's core: the state and fault estimator of eqs. (5)-(8) and
//! the adaptive event trigger of eqs. (10)-(12). Pure: no DDS, no clock.
//!
//! [`Observer::step`] follows docs/model.md's order exactly: with y(k) and the
//! u(k) applied, it completes the estimate of step k and prepares k + 1.
//! [`Trigger::step`] then decides on that estimate whether to transmit.

pub mod machine;
#[cfg(feature = "node")]
pub mod node;

use ftc_params::{Model, TriggerLaw, TriggerParams, Vect};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};

/// The estimate of one step.
#[derive(Debug, Clone)]
pub struct Estimate<D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    pub x_hat: Vect<D>,
    pub f_a_hat: Vect<D>,
    pub f_s_hat: Vect<D>,
    /// delta(k) = y(k) - C x_hat(k) - F f_s_hat(k).
    pub residual: Vect<D>,
}

/// The fault observer of eqs. (5)-(8).
#[derive(Debug, Clone)]
pub struct Observer<D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    est: Estimate<D>,
    x_next: Vect<D>,
    f_a_next: Vect<D>,
    /// V(k+1) of eq. (6); V(k) while step k runs, until it is replaced.
    v_next: Vect<D>,
    steps: u64,
}

impl<D: Dim + Copy> Observer<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    pub fn new(
        model: &Model<D>,
        x_hat0: &nalgebra::DVector<f64>,
        f_a_hat0: &nalgebra::DVector<f64>,
    ) -> Observer<D> {
        let x_hat = ftc_params::model::pad_vec(x_hat0, model.d);
        let f_a_hat = ftc_params::model::pad_vec(f_a_hat0, model.d);
        Observer {
            est: Estimate {
                x_hat: x_hat.clone(),
                f_a_hat: f_a_hat.clone(),
                f_s_hat: model.zeros(),
                residual: model.zeros(),
            },
            x_next: x_hat,
            f_a_next: f_a_hat,
            v_next: model.zeros(),
            steps: 0,
        }
    }

    /// The estimate of the last step run.
    pub fn estimate(&self) -> &Estimate<D> {
        &self.est
    }

    /// How many steps have run.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Continues a run from a published estimate: given the estimate of
    /// step s and the y(s), u(s) it was made with, prepares step s + 1
    /// exactly as `step` would have (the estimate, residual and eqs. 5-7).
    pub fn resume(&mut self, model: &Model<D>, est: &Estimate<D>, y: &Vect<D>, u: &Vect<D>) {
        let e = &mut self.est;
        e.x_hat.copy_from(&est.x_hat);
        e.f_a_hat.copy_from(&est.f_a_hat);
        e.f_s_hat.copy_from(&est.f_s_hat);
        self.predict(model, y, u);
        self.steps = self.steps.max(1);
    }

    /// One step, with y(k) and the control u(k) applied at k.
    #[inline(always)]
    pub fn step(&mut self, model: &Model<D>, y: &Vect<D>, u: &Vect<D>) -> &Estimate<D> {
        // The prediction made last step becomes the estimate of this one.
        self.est.x_hat.copy_from(&self.x_next);
        self.est.f_a_hat.copy_from(&self.f_a_next);
        let e = &mut self.est;
        // 1. f_s_hat(k) = V(k) - M1 y(k)   (eq. 8); f_s_hat(0) = 0
        // (V(k) is v_next until `predict` replaces it with V(k+1))
        if self.steps == 0 {
            e.f_s_hat.fill(0.0);
        } else {
            e.f_s_hat.copy_from(&self.v_next);
            e.f_s_hat.gemv(-1.0, &model.m1, y, 1.0);
        }
        self.predict(model, y, u);
        self.steps += 1;
        &self.est
    }

    /// From x_hat(k), f_a_hat(k), f_s_hat(k) and y(k), u(k): the residual
    /// delta(k) and the predictions of step k + 1 (eqs. 5-7).
    #[inline(always)]
    fn predict(&mut self, model: &Model<D>, y: &Vect<D>, u: &Vect<D>) {
        let e = &mut self.est;
        // 3. delta(k) = y(k) - C x_hat(k) - F f_s_hat(k)
        e.residual.copy_from(y);
        e.residual.gemv(-1.0, &model.c_mat, &e.x_hat, 1.0);
        e.residual.gemv(-1.0, &model.f, &e.f_s_hat, 1.0);
        // 4. p(k) = A x_hat(k) + B u(k) + E f_a_hat(k), held in x_next
        model.advance(&mut self.x_next, &e.x_hat, u, &e.f_a_hat);
        // V(k+1) = M1 C p(k) + M2 delta(k)   (eq. 6)
        self.v_next.gemv(1.0, &model.m1_c, &self.x_next, 0.0);
        self.v_next.gemv(1.0, &model.m2, &e.residual, 1.0);
        // x_hat(k+1) = p(k) + L delta(k)   (eq. 5)
        self.x_next.gemv(1.0, &model.l_obs, &e.residual, 1.0);
        // f_a_hat(k+1) = f_a_hat(k) + H delta(k)   (eq. 7)
        self.f_a_next.copy_from(&e.f_a_hat);
        self.f_a_next.gemv(1.0, &model.h_gain, &e.residual, 1.0);
    }
}

/// What the trigger decided at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriggerStatus {
    pub fired: bool,
    /// ||e(k)||, before the reset a firing causes.
    pub err_norm: f64,
    /// sigma(k) ||x_hat(k)|| + eps.
    pub threshold: f64,
    /// sigma(k), the value the test used.
    pub sigma: f64,
    /// Steps since the last transmission (0 when fired).
    pub silent_steps: u64,
    /// This step starts a stall: silent for `stall_steps` with ||e|| > eps.
    pub stall_started: bool,
}

/// Where a trigger continues from: the last firing was at k_t with packet
/// (x_hat, f_a_hat, u); step s (>= k_t) used sigma(s), saw ||e(s)|| and
/// had (or not) reported a stall since k_t.
#[derive(Debug, Clone, Copy)]
pub struct TriggerResume<'a, D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    pub k_t: u64,
    pub x_hat_t: &'a Vect<D>,
    pub f_a_hat_t: &'a Vect<D>,
    pub u_t: &'a Vect<D>,
    pub s: u64,
    pub sigma_s: f64,
    pub err_s: f64,
    pub in_stall: bool,
}

/// [`Trigger`]'s last transmission before the first.
const NEVER: u64 = u64::MAX;

/// The adaptive event trigger of eqs. (10)-(12), with the three laws.
///
/// `repr(C)`, what a step reads first (the law's numbers, sigma, the
/// reference and what advances it, the last firing, two flags: 136 bytes
/// at D = 2), then what only a firing or a stall writes, and sigma(0):
/// `ftc sim` reads it for every agent at every step, and with the
/// observer before it (120 bytes) a step reads four cache lines.
#[derive(Debug, Clone)]
#[repr(C)]
pub struct Trigger<D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    lambda: f64,
    mu: f64,
    h: f64,
    eps: f64,
    stall_steps: u64,
    max_silence: u64,
    sigma: f64,
    /// x_hat(k_t) (law `paper`) or the prediction x_bar(k | k_t) (`predictive`).
    reference: Vect<D>,
    /// u(k_t) and f_a_hat(k_t) of the last packet, held by the predictor.
    u_t: Vect<D>,
    f_a_t: Vect<D>,
    tmp: Vect<D>,
    /// The step of the last transmission; NEVER before the first (an
    /// `Option` would take 16 bytes).
    last_fire: u64,
    law: TriggerLaw,
    in_stall: bool,
    /// Read by no step: only `params`.
    sigma0: f64,
    /// Transmissions so far.
    pub transmissions: u64,
    /// Stalls detected so far.
    pub stalls: u64,
}

impl<D: Dim + Copy> Trigger<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    pub fn new(model: &Model<D>, params: TriggerParams) -> Trigger<D> {
        let mut t = Trigger {
            lambda: 0.0,
            mu: 0.0,
            h: 0.0,
            eps: 0.0,
            stall_steps: 0,
            max_silence: 0,
            sigma: params.sigma0,
            reference: model.zeros(),
            u_t: model.zeros(),
            f_a_t: model.zeros(),
            tmp: model.zeros(),
            last_fire: NEVER,
            law: params.law,
            in_stall: false,
            sigma0: 0.0,
            transmissions: 0,
            stalls: 0,
        };
        t.set_params(params);
        t
    }

    /// The law and its numbers.
    pub fn params(&self) -> TriggerParams {
        TriggerParams {
            law: self.law,
            lambda: self.lambda,
            mu: self.mu,
            h: self.h,
            sigma0: self.sigma0,
            eps: self.eps,
            stall_steps: self.stall_steps,
            max_silence: self.max_silence,
        }
    }

    /// Changes the law and its numbers from the next step on (sigma goes
    /// on from its current value: sigma(0) matters only at the start).
    pub fn set_params(&mut self, p: TriggerParams) {
        let TriggerParams {
            law,
            lambda,
            mu,
            h,
            sigma0,
            eps,
            stall_steps,
            max_silence,
        } = p;
        self.law = law;
        self.lambda = lambda;
        self.mu = mu;
        self.h = h;
        self.sigma0 = sigma0;
        self.eps = eps;
        self.stall_steps = stall_steps;
        self.max_silence = max_silence;
    }

    /// The step of the last transmission.
    pub fn last_fire(&self) -> Option<u64> {
        (self.last_fire != NEVER).then_some(self.last_fire)
    }

    /// Continues a run (see [`TriggerResume`]). Leaves the trigger ready
    /// for step s + 1 exactly as `step` would have.
    pub fn resume(&mut self, model: &Model<D>, r: &TriggerResume<'_, D>) {
        self.reference.copy_from(r.x_hat_t);
        self.u_t.copy_from(r.u_t);
        self.f_a_t.copy_from(r.f_a_hat_t);
        if self.law == TriggerLaw::Predictive {
            for _ in r.k_t..r.s {
                model.advance(&mut self.tmp, &self.reference, &self.u_t, &self.f_a_t);
                self.reference.copy_from(&self.tmp);
            }
        }
        let (sigma_s, err_s) = (r.sigma_s, r.err_s);
        self.sigma = sigma_s + self.h * (-self.lambda * sigma_s + self.mu * err_s);
        self.last_fire = r.k_t;
        self.in_stall = r.in_stall;
    }

    /// Decides, at step k, on the estimate of step k and the u(k) applied.
    #[inline]
    pub fn step(
        &mut self,
        model: &Model<D>,
        k: u64,
        est: &Estimate<D>,
        u: &Vect<D>,
    ) -> TriggerStatus {
        let first = self.last_fire == NEVER;
        if !first && self.law == TriggerLaw::Predictive {
            // x_bar(k | k_t) = A x_bar(k-1 | k_t) + B u(k_t) + E f_a_hat(k_t)   (eqs. 35-36)
            model.advance(&mut self.tmp, &self.reference, &self.u_t, &self.f_a_t);
            self.reference.copy_from(&self.tmp);
        }
        // e(k) = x_hat(k_t) - x_hat(k)   (eq. 10), or x_bar(k | k_t) - x_hat(k)
        let err_norm = if first {
            0.0
        } else {
            self.reference.metric_distance(&est.x_hat)
        };
        let sigma = self.sigma;
        let threshold = sigma * est.x_hat.norm() + self.eps;
        // eq. (11), with the absolute floor eps
        let heartbeat =
            self.max_silence > 0 && self.last_fire().is_some_and(|t| k - t >= self.max_silence);
        let fired = first || self.law == TriggerLaw::Periodic || err_norm >= threshold || heartbeat;
        // sigma(k+1) = sigma(k) + h (-lambda sigma(k) + mu ||e(k)||)   (eq. 12, Euler)
        self.sigma = sigma + self.h * (-self.lambda * sigma + self.mu * err_norm);
        let silent_steps;
        let mut stall_started = false;
        if fired {
            self.reference.copy_from(&est.x_hat);
            self.u_t.copy_from(u);
            self.f_a_t.copy_from(&est.f_a_hat);
            self.last_fire = k;
            self.transmissions += 1;
            self.in_stall = false;
            silent_steps = 0;
        } else {
            silent_steps = k - self.last_fire().unwrap_or(k);
            if self.stall_steps > 0
                && !self.in_stall
                && silent_steps >= self.stall_steps
                && err_norm > self.eps + 1e-6
            {
                self.in_stall = true;
                self.stalls += 1;
                stall_started = true;
            }
        }
        TriggerStatus {
            fired,
            err_norm,
            threshold,
            sigma,
            silent_steps,
            stall_started,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ftc_params::testing::paper;
    use nalgebra::{Const, Vector2};

    #[test]
    fn first_observer_steps_by_hand() {
        let (sc, model) = paper();
        let mut obs = Observer::new(&model, &sc.x_hat0[0], &sc.f_a_hat0[0]);
        let y0 = Vector2::new(0.9, 0.2);
        let u0 = Vector2::new(0.5, 0.0);
        let e = obs.step(&model, &y0, &u0).clone();
        // Step 0: x_hat = 0, f_a_hat = 0, f_s_hat = 0, delta = y.
        assert_eq!(e.x_hat, Vector2::zeros());
        assert_eq!(e.f_s_hat, Vector2::zeros());
        assert_eq!(e.residual, y0);
        // p = B u = [0.05, 0.45]; x_hat(1) = p + L y; V(1) = M1 C p + M2 y; f_a_hat(1) = H y.
        let (l, h, m2) = (&sc.l_obs, &sc.h_gain, &sc.m2);
        let p = [0.05, 0.45];
        let x1 = [
            p[0] + l[(0, 0)] * 0.9 + l[(0, 1)] * 0.2,
            p[1] + l[(1, 0)] * 0.9 + l[(1, 1)] * 0.2,
        ];
        let fa1 = h[(0, 0)] * 0.9 + h[(0, 1)] * 0.2;
        // M1 C = [0, -1] C = [0, -0.2]
        let v1 = -0.2 * p[1] + m2[(0, 0)] * 0.9 + m2[(0, 1)] * 0.2;
        let y1 = Vector2::new(1.0, 0.5);
        let e1 = obs.step(&model, &y1, &u0).clone();
        assert!((e1.x_hat[0] - x1[0]).abs() < 1e-15 && (e1.x_hat[1] - x1[1]).abs() < 1e-15);
        assert!((e1.f_a_hat[0] - fa1).abs() < 1e-15);
        // f_s_hat(1) = V(1) - M1 y(1) = V(1) + y1[1]
        assert!(
            (e1.f_s_hat[0] - (v1 + 0.5)).abs() < 1e-15,
            "{} vs {}",
            e1.f_s_hat[0],
            v1 + 0.5
        );
        // delta(1) = y(1) - C x_hat(1) - F f_s_hat(1)
        let d0 = 1.0 - (0.1 * x1[0] + 0.8 * x1[1]);
        let d1 = 0.5 - 0.2 * x1[1] - (v1 + 0.5);
        assert!((e1.residual[0] - d0).abs() < 1e-14 && (e1.residual[1] - d1).abs() < 1e-14);
        assert_eq!(obs.steps(), 2);
    }

    fn est(x: [f64; 2]) -> Estimate<Const<2>> {
        Estimate {
            x_hat: Vector2::new(x[0], x[1]),
            f_a_hat: Vector2::zeros(),
            f_s_hat: Vector2::zeros(),
            residual: Vector2::zeros(),
        }
    }

    #[test]
    fn paper_law_fires_on_first_step_and_on_threshold() {
        let (sc, model) = paper();
        let mut p = sc.trigger[1].clone();
        p.sigma0 = 0.1;
        p.eps = 0.0;
        let mut t = Trigger::new(&model, p);
        let u = Vector2::zeros();
        let s0 = t.step(&model, 0, &est([1.0, 0.0]), &u);
        assert!(s0.fired && s0.err_norm == 0.0 && s0.sigma == 0.1);
        // sigma(1) = 0.1 + 1 (-0.1 + 0) = 0
        let s1 = t.step(&model, 1, &est([1.0, 0.0]), &u);
        assert_eq!(s1.sigma, 0.0);
        // e = 0 >= 0 * 1 + 0: fires (the law's edge case at sigma = 0).
        assert!(s1.fired);
        let mut p2 = sc.trigger[1].clone();
        p2.sigma0 = 0.5;
        p2.h = 0.5;
        let mut t2 = Trigger::new(&model, p2);
        t2.step(&model, 0, &est([1.0, 0.0]), &u);
        // sigma(1) = 0.5 + 0.5 (-0.5 + 0) = 0.25;
        // ||e|| = 0.3 < 0.25 * ||x_hat|| = 0.25 * 1.3 = 0.325: silent
        let s = t2.step(&model, 1, &est([1.3, 0.0]), &u);
        assert!(!s.fired, "{s:?}");
        assert!((s.err_norm - 0.3).abs() < 1e-15 && (s.threshold - 0.325).abs() < 1e-15);
        // sigma(2) = 0.25 + 0.5 (-0.25 + 0.3) = 0.275
        let s = t2.step(&model, 2, &est([2.0, 0.0]), &u);
        assert!((s.sigma - 0.275).abs() < 1e-15, "{s:?}");
        // ||e|| = 1.0 >= 0.275 * 2 = 0.55: fires
        assert!(s.fired);
        assert_eq!(t2.transmissions, 2);
    }

    #[test]
    fn predictive_law_uses_the_model_prediction() {
        let (sc, model) = paper();
        let mut p = sc.trigger[1].clone();
        p.law = TriggerLaw::Predictive;
        p.eps = 1e-9;
        p.sigma0 = 0.0;
        p.mu = 1e-12;
        let mut t = Trigger::new(&model, p);
        let u = Vector2::new(0.5, 0.0);
        let x0 = Vector2::new(1.0, -1.0);
        assert!(t.step(&model, 0, &est([x0[0], x0[1]]), &u).fired);
        // If the estimate follows the nominal model exactly, nothing fires.
        let mut x = x0;
        for k in 1..10 {
            x = model.a * x + model.b * u;
            let s = t.step(&model, k, &est([x[0], x[1]]), &u);
            assert!(!s.fired, "step {k}: {s:?}");
        }
    }

    #[test]
    fn periodic_law_always_fires() {
        let (sc, model) = paper();
        let mut p = sc.trigger[1].clone();
        p.law = TriggerLaw::Periodic;
        let mut t = Trigger::new(&model, p);
        for k in 0..5 {
            assert!(t.step(&model, k, &est([1.0, 1.0]), &Vector2::zeros()).fired);
        }
    }
}
