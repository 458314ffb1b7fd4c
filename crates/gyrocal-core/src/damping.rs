//! Levenberg-Marquardt damping: the one schedule the damped Gauss-Newton solvers share (the
//! camera calibration's refinement, the spot fit, the gyro fit and the rig's bundle
//! adjustment).
//!
//! Each solver keeps its own normal equations, because their forms are what makes each fast:
//! fixed arrays of 11 and 7 parameters (Marquardt's multiplicative damping of the diagonal), the
//! gyro's 52 Jacobi-scaled parameters in nalgebra (an added multiple of the identity), the rig's
//! Schur-reduced system in faer. What they share is how the damping moves: a trial step is
//! solved at the current `lambda`; a rejected one (its cost rose, its system was singular, it
//! left the model's domain) is retried with `lambda` raised, an accepted one eases it for the
//! next iteration. [`Damping::step`] is that loop, so the policy and its constants sit in one
//! place per solver.

/// The damping parameter and its schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Damping {
    /// The current damping (the solvers' `lambda`).
    pub lambda: f64,
    /// Factor raising `lambda` after a rejected trial.
    pub raise: f64,
    /// Factor easing `lambda` after an accepted one.
    pub ease: f64,
    /// The least `lambda` easing reaches.
    pub floor: f64,
    /// The damping at which the search gives up: a step that no damping below it makes
    /// acceptable means the minimum is reached to working precision.
    pub ceiling: f64,
    /// Most trials per step.
    pub max_trials: u32,
}

impl Damping {
    /// A schedule starting at `lambda`, raised tenfold per rejection and eased tenfold per
    /// acceptance down to `floor`, with neither a ceiling nor a trial limit.
    pub const fn new(lambda: f64, floor: f64) -> Self {
        Damping {
            lambda,
            raise: 10.0,
            ease: 0.1,
            floor,
            ceiling: f64::INFINITY,
            max_trials: u32::MAX,
        }
    }

    /// `trial(lambda)` with `lambda` raised until a trial is accepted (`Ok(Some)`), which then
    /// eases it; `Ok(None)` when the ceiling or the trial limit comes first. A trial's error ends
    /// the search and is returned.
    #[inline]
    pub fn step<T, E>(
        &mut self,
        mut trial: impl FnMut(f64) -> Result<Option<T>, E>,
    ) -> Result<Option<T>, E> {
        let mut trials = 0;
        while trials < self.max_trials && self.lambda < self.ceiling {
            trials += 1;
            if let Some(accepted) = trial(self.lambda)? {
                self.lambda = (self.lambda * self.ease).max(self.floor);
                return Ok(Some(accepted));
            }
            self.lambda *= self.raise;
        }
        Ok(None)
    }

    /// [`Damping::step`] for trials that cannot fail.
    #[inline]
    pub fn try_steps<T>(&mut self, mut trial: impl FnMut(f64) -> Option<T>) -> Option<T> {
        let r: Result<Option<T>, core::convert::Infallible> = self.step(|l| Ok(trial(l)));
        match r {
            Ok(v) => v,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raises_until_accepted_then_eases() {
        let mut d = Damping::new(1e-3, 1e-9);
        let mut seen = [0.0; 4];
        let mut n = 0;
        let got = d.try_steps(|l| {
            seen[n] = l;
            n += 1;
            (l >= 1e-1).then_some(l)
        });
        assert_eq!(n, 3);
        assert_eq!(seen[..3], [1e-3, 1e-3 * 10.0, 1e-3 * 10.0 * 10.0]);
        assert_eq!(got, Some(seen[2]));
        assert_eq!(d.lambda, seen[2] * 0.1);
    }

    #[test]
    fn stops_at_the_ceiling_the_trial_limit_and_the_first_error() {
        let mut d = Damping {
            ceiling: 1e-1,
            ..Damping::new(1e-3, 1e-9)
        };
        let mut n = 0;
        assert_eq!(
            d.try_steps(|_| {
                n += 1;
                None::<()>
            }),
            None
        );
        assert_eq!(n, 2); // 1e-3 and 1e-2; 1e-1 reaches the ceiling
        let mut d = Damping {
            max_trials: 3,
            ..Damping::new(1.0, 1e-9)
        };
        n = 0;
        assert_eq!(
            d.try_steps(|_| {
                n += 1;
                None::<()>
            }),
            None
        );
        assert_eq!(n, 3);
        let mut d = Damping::new(1.0, 1e-9);
        assert_eq!(
            d.step(|_| Err::<Option<()>, _>("singular")),
            Err("singular")
        );
        // Easing stops at the floor.
        let mut d = Damping::new(1e-9, 1e-9);
        assert_eq!(d.try_steps(Some), Some(1e-9));
        assert_eq!(d.lambda, 1e-9);
    }
}
