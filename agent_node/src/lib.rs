//! The agent's core: the plant of eq. (3) with fault injection, and the
//! delay compensator of eqs. (15)-(18). Pure: no DDS, no clock, no I/O.
//!
//! Per step k, in docs/model.md's order: the compensator gives u(k) from the
//! newest control sequence that has arrived; [`Plant::output`] gives y(k);
//! after the observer and controller have run, [`Plant::advance`] applies
//! x(k+1) = A x(k) + B u(k) + E f_a(k).

pub mod machine;
#[cfg(feature = "node")]
pub mod node;

use ftc_params::rng::{normal_at, stream_seed};
use ftc_params::{Fault, FaultKind, FaultShape, Model, Scenario, Vect};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};

/// Value of one fault signal at step k (0 outside [onset, end)).
pub fn fault_value(f: &Fault, k: u64) -> f64 {
    if k < f.onset || f.end.is_some_and(|e| k >= e) {
        return 0.0;
    }
    let dk = (k - f.onset) as f64;
    let shape = match f.shape {
        FaultShape::Step => f.amplitude,
        FaultShape::Ramp => f.amplitude * dk,
        FaultShape::Sine => f.amplitude * (f.frequency * dk + f.phase).sin(),
        FaultShape::Square => {
            if (((k - f.onset) % f.period) as f64) < f.duty * f.period as f64 {
                f.amplitude
            } else {
                0.0
            }
        }
        FaultShape::Exponential => f.amplitude * (1.0 - (-dk / f.tau).exp()),
        FaultShape::Noise => {
            let kind = match f.kind {
                FaultKind::Actuator => 1,
                FaultKind::Sensor => 2,
            };
            f.amplitude
                * normal_at(stream_seed(
                    f.seed,
                    &[f.agent as u64, kind, f.component as u64, k],
                ))
        }
    };
    f.offset + shape
}

/// The faults of one agent.
#[derive(Debug, Clone, Default)]
pub struct FaultSet {
    pub faults: Vec<Fault>,
}

impl FaultSet {
    /// The scenario's faults on agent `i`.
    pub fn for_agent(sc: &Scenario, i: usize) -> FaultSet {
        FaultSet {
            faults: sc.faults.iter().filter(|f| f.agent == i).cloned().collect(),
        }
    }

    /// Adds a fault at run time (e.g. injected by a user over ROS).
    pub fn inject(&mut self, f: Fault) {
        self.faults.push(f);
    }

    /// Fills f_a(k) and f_s(k); faults on one component add up.
    pub fn fill<D: Dim>(&self, k: u64, f_a: &mut Vect<D>, f_s: &mut Vect<D>)
    where
        DefaultAllocator: Allocator<D>,
    {
        f_a.fill(0.0);
        f_s.fill(0.0);
        for f in &self.faults {
            let v = fault_value(f, k);
            match f.kind {
                FaultKind::Actuator => f_a[f.component] += v,
                FaultKind::Sensor => f_s[f.component] += v,
            }
        }
    }
}

/// The plant x(k+1) = A x + B u + E f_a, y = C x + F f_s (eq. 3).
#[derive(Debug, Clone)]
pub struct Plant<D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    /// x(k).
    pub x: Vect<D>,
    /// y(k), after [`Plant::output`].
    pub y: Vect<D>,
    /// f_a(k), f_s(k): the faults injected at step k.
    pub f_a: Vect<D>,
    pub f_s: Vect<D>,
    pub faults: FaultSet,
    next: Vect<D>,
}

impl<D: Dim + Copy> Plant<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    pub fn new(model: &Model<D>, x0: &nalgebra::DVector<f64>, faults: FaultSet) -> Plant<D> {
        Plant {
            x: ftc_params::model::pad_vec(x0, model.d),
            y: model.zeros(),
            f_a: model.zeros(),
            f_s: model.zeros(),
            faults,
            next: model.zeros(),
        }
    }

    /// Injects the faults of step k and computes y(k) = C x(k) + F f_s(k).
    #[inline]
    pub fn output(&mut self, model: &Model<D>, k: u64) -> &Vect<D> {
        self.faults.fill(k, &mut self.f_a, &mut self.f_s);
        self.y.gemv(1.0, &model.c_mat, &self.x, 0.0);
        self.y.gemv(1.0, &model.f, &self.f_s, 1.0);
        &self.y
    }

    /// x(k+1) = A x(k) + B u(k) + E f_a(k), with the f_a(k) of [`Plant::output`].
    #[inline]
    pub fn advance(&mut self, model: &Model<D>, u: &Vect<D>) {
        model.advance(&mut self.next, &self.x, u, &self.f_a);
        self.x.copy_from(&self.next);
    }
}

/// What the compensator did with an arriving control sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offer {
    /// Newer than anything held: it is now the one applied.
    Accepted,
    /// Not newer than the held one (eqs. 15-16): ignored.
    Stale,
    /// The same stamp again (a duplicate): ignored.
    Duplicate,
    /// Stamped after the current step: refused.
    FromFuture,
    /// Not tau_bar + 1 controls long: refused.
    WrongLength,
}

/// The delay compensator of eqs. (15)-(18): keeps the sequence with the
/// newest stamp k* and applies u(k) = U[min(k - k*, tau_bar)].
#[derive(Debug, Clone)]
pub struct DelayCompensator<D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    /// k* of eq. (16), once a sequence has arrived.
    pub newest: Option<u64>,
    seq: Vec<Vect<D>>,
    tau_bar: usize,
    /// Off = the ablation that applies U[0] of the newest sequence.
    pub compensate: bool,
}

impl<D: Dim + Copy> DelayCompensator<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    pub fn new(model: &Model<D>, compensate: bool) -> DelayCompensator<D> {
        DelayCompensator {
            newest: None,
            seq: (0..=model.tau_bar).map(|_| model.zeros()).collect(),
            tau_bar: model.tau_bar,
            compensate,
        }
    }

    /// A control sequence U stamped `stamp` arrives while the agent is at step `now`.
    pub fn offer(&mut self, now: u64, stamp: u64, seq: &[Vect<D>]) -> Offer {
        if seq.len() != self.tau_bar + 1 {
            return Offer::WrongLength;
        }
        if stamp > now {
            return Offer::FromFuture;
        }
        match self.newest {
            Some(k) if stamp == k => return Offer::Duplicate,
            Some(k) if stamp < k => return Offer::Stale,
            _ => {}
        }
        for (dst, src) in self.seq.iter_mut().zip(seq) {
            dst.copy_from(src);
        }
        self.newest = Some(stamp);
        Offer::Accepted
    }

    /// The sequence held (its stamp k* and U), if any.
    pub fn sequence(&self) -> Option<(u64, &[Vect<D>])> {
        self.newest.map(|k| (k, self.seq.as_slice()))
    }

    /// The index into U applied at step k (eq. 18), if a sequence is held.
    pub fn index(&self, k: u64) -> Option<usize> {
        let ks = self.newest?;
        if !self.compensate {
            return Some(0);
        }
        Some(((k.saturating_sub(ks)) as usize).min(self.tau_bar))
    }

    /// u(k): U[min(k - k*, tau_bar)], or 0 before any sequence.
    #[inline]
    pub fn control(&self, k: u64, u: &mut Vect<D>) {
        match self.index(k) {
            Some(i) => u.copy_from(&self.seq[i]),
            None => u.fill(0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ftc_params::{FaultKind, FaultShape};
    use nalgebra::{Const, DMatrix, Vector2};

    fn fault(shape: FaultShape, onset: u64, end: Option<u64>) -> Fault {
        Fault {
            name: "f".into(),
            agent: 0,
            kind: FaultKind::Sensor,
            component: 0,
            shape,
            onset,
            end,
            amplitude: 2.0,
            frequency: 0.2,
            phase: 0.0,
            offset: 0.0,
            period: 4,
            duty: 0.5,
            tau: 10.0,
            seed: 0,
        }
    }

    #[test]
    fn fault_shapes() {
        assert_eq!(fault_value(&fault(FaultShape::Step, 100, None), 99), 0.0);
        assert_eq!(fault_value(&fault(FaultShape::Step, 100, None), 100), 2.0);
        assert_eq!(
            fault_value(&fault(FaultShape::Step, 100, Some(110)), 110),
            0.0
        );
        assert_eq!(fault_value(&fault(FaultShape::Ramp, 60, None), 70), 20.0);
        let s = fault_value(&fault(FaultShape::Sine, 120, None), 125);
        assert!((s - 2.0 * 1.0f64.sin()).abs() < 1e-15);
        let sq: Vec<f64> = (0..8)
            .map(|k| fault_value(&fault(FaultShape::Square, 0, None), k))
            .collect();
        assert_eq!(sq, vec![2.0, 2.0, 0.0, 0.0, 2.0, 2.0, 0.0, 0.0]);
        let ex = fault_value(&fault(FaultShape::Exponential, 0, None), 10);
        assert!((ex - 2.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-15);
        let n1 = fault_value(&fault(FaultShape::Noise, 0, None), 5);
        assert_eq!(n1, fault_value(&fault(FaultShape::Noise, 0, None), 5));
        assert_ne!(n1, fault_value(&fault(FaultShape::Noise, 0, None), 6));
    }

    fn tiny_model() -> Model<Const<2>> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/paper.yaml");
        let sc = Scenario::load(&path, &Default::default()).unwrap();
        Model::new(&sc, Const::<2>)
    }

    #[test]
    fn plant_step_by_hand() {
        let model = tiny_model();
        let x0 = nalgebra::DVector::from_vec(vec![1.0, 1.0]);
        let mut p = Plant::new(&model, &x0, FaultSet::default());
        let y = *p.output(&model, 0);
        // y = C x = [0.1 + 0.8, 0.2]
        assert_eq!(y, Vector2::new(0.1 + 0.8, 0.2));
        p.advance(&model, &Vector2::new(1.0, 0.0));
        // x' = A x + B u = [0.5 + 0.1, 1.1 + 0.9]
        assert!((p.x - Vector2::new(0.6, 2.0)).norm() < 1e-15);
        let _ = DMatrix::<f64>::zeros(1, 1);
    }

    #[test]
    fn compensator_newest_stamp_wins_and_picks_the_delay() {
        let model = tiny_model();
        let mut c = DelayCompensator::new(&model, true);
        let mut u = Vector2::new(9.0, 9.0);
        c.control(0, &mut u);
        assert_eq!(u, Vector2::zeros());
        let seq: Vec<_> = (0..4).map(|i| Vector2::new(i as f64, 0.0)).collect();
        assert_eq!(c.offer(5, 3, &seq), Offer::Accepted);
        assert_eq!(c.offer(5, 3, &seq), Offer::Duplicate);
        assert_eq!(c.offer(5, 2, &seq), Offer::Stale);
        assert_eq!(c.offer(5, 6, &seq), Offer::FromFuture);
        assert_eq!(c.offer(5, 4, &seq[..3]), Offer::WrongLength);
        c.control(5, &mut u);
        assert_eq!(u[0], 2.0); // k - k* = 2
        c.control(50, &mut u);
        assert_eq!(u[0], 3.0); // held at U[tau_bar]
        c.compensate = false;
        c.control(5, &mut u);
        assert_eq!(u[0], 0.0);
    }
}
