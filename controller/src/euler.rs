//! Forward Euler with any controllers: what a lockstep run of the runtime computes, in one
//! loop, as the reference its runs are checked against bit for bit.

use crate::{Controller, ControllerError, Neighbours, Observation, Params, RunInfo, checked};

/// A swarm to integrate: whom each agent reads and what its controller is told.
#[derive(Debug, Clone)]
pub struct Swarm<'a> {
    /// Per agent (0-based), the 0-based labels of the neighbours it reads, in order.
    pub neighbours: Vec<Vec<usize>>,
    /// The run's neighbourhood, as [`RunInfo::neighbourhood`] says it.
    pub neighbourhood: Neighbours,
    /// The time step.
    pub dt: f64,
    /// The controllers' parameters.
    pub params: &'a Params,
}

/// `controllers[i]` initialised as agent `i + 1` of `swarm`.
pub fn init<C: Controller>(
    controllers: &mut [C],
    swarm: &Swarm<'_>,
) -> Result<(), ControllerError> {
    let n = controllers.len();
    for (i, c) in controllers.iter_mut().enumerate() {
        let ids: Vec<usize> = swarm.neighbours[i].iter().map(|j| j + 1).collect();
        c.init(&RunInfo {
            id: i + 1,
            n,
            dt: swarm.dt,
            neighbourhood: swarm.neighbourhood,
            neighbour_ids: &ids,
            params: swarm.params,
        })?;
    }
    Ok(())
}

/// Forward Euler `p += dt * u` for `steps` steps from `p0`, `u_i` from `controllers[i]`'s
/// [`Controller::step`] at `t_k = k dt`, except that agent `i` has `u_i = 0` in step `k` when
/// `held(k, i)` (its controller is not called then, as in a run). The controllers are used as
/// they are: call [`init`] first.
pub fn euler_with<C: Controller>(
    controllers: &mut [C],
    swarm: &Swarm<'_>,
    p0: &[[f64; 2]],
    steps: u64,
    mut held: impl FnMut(u64, usize) -> bool,
) -> Result<Vec<[f64; 2]>, ControllerError> {
    let n = p0.len();
    let ids: Vec<Vec<usize>> = swarm
        .neighbours
        .iter()
        .map(|nb| nb.iter().map(|j| j + 1).collect())
        .collect();
    let mut p = p0.to_vec();
    let mut u = vec![[0.0; 2]; n];
    let mut seen = Vec::with_capacity(n);
    for k in 0..steps {
        let t = k as f64 * swarm.dt;
        for (i, (c, u_i)) in controllers.iter_mut().zip(u.iter_mut()).enumerate() {
            if held(k, i) {
                *u_i = [0.0; 2];
                continue;
            }
            seen.clear();
            seen.extend(swarm.neighbours[i].iter().map(|&j| p[j]));
            let obs = Observation {
                tick: k,
                t,
                dt: swarm.dt,
                id: i + 1,
                n,
                position: p[i],
                neighbour_ids: &ids[i],
                neighbours: &seen,
            };
            *u_i = checked(c.step(&obs)?)?;
        }
        for (p_i, u_i) in p.iter_mut().zip(&u) {
            p_i[0] += swarm.dt * u_i[0];
            p_i[1] += swarm.dt * u_i[1];
        }
    }
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Builtin;
    use formation::{FormationSpec, Law, ManeuverFeedforward};

    /// The paper's laws through the trait give what `Formation::euler` gives, bit for bit.
    #[test]
    fn the_builtin_laws_through_the_trait_equal_formation_euler() {
        for (law, maneuver_feedforward) in [
            (Law::Rotational, ManeuverFeedforward::Tangent),
            (Law::FreeReflection, ManeuverFeedforward::Tangent),
            (Law::Augmented, ManeuverFeedforward::Tangent),
            (Law::Maneuver, ManeuverFeedforward::Tangent),
            (Law::Maneuver, ManeuverFeedforward::Secant),
        ] {
            let setup = FormationSpec {
                n: 7,
                law,
                leader: 3.into(),
                maneuver_feedforward,
                ..FormationSpec::default()
            }
            .build()
            .expect("a valid spec");
            let f = &setup.formation;
            let steps = 400;
            let expected = f.euler(&setup.initial, setup.spec.dt, steps);
            let mut controllers: Vec<Builtin> =
                f.agent_laws().into_iter().map(Builtin::new).collect();
            let params = Params::new();
            let swarm = Swarm {
                neighbours: (0..7).map(|i| Neighbours::Tree.of(f, i)).collect(),
                neighbourhood: Neighbours::Tree,
                dt: setup.spec.dt,
                params: &params,
            };
            init(&mut controllers, &swarm).expect("init");
            let p0: Vec<[f64; 2]> = setup.initial.iter().map(|p| [p.x, p.y]).collect();
            let got = euler_with(&mut controllers, &swarm, &p0, steps, |_, _| false)
                .expect("the laws give commands");
            for (e, g) in expected.iter().zip(&got) {
                assert_eq!(
                    e.x.to_bits(),
                    g[0].to_bits(),
                    "{law} {maneuver_feedforward}"
                );
                assert_eq!(
                    e.y.to_bits(),
                    g[1].to_bits(),
                    "{law} {maneuver_feedforward}"
                );
            }
        }
    }

    struct Nan;
    impl Controller for Nan {
        fn step(&mut self, _: &Observation<'_>) -> Result<[f64; 2], ControllerError> {
            Ok([f64::NAN, 0.0])
        }
    }

    #[test]
    fn a_command_that_is_not_finite_ends_the_integration() {
        let params = Params::new();
        let swarm = Swarm {
            neighbours: vec![vec![1], vec![0]],
            neighbourhood: Neighbours::All,
            dt: 0.1,
            params: &params,
        };
        let got = euler_with(&mut [Nan, Nan], &swarm, &[[0.0; 2]; 2], 3, |_, _| false);
        assert!(matches!(got, Err(ControllerError::BadCommand(_))));
    }
}
