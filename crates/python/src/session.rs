//! One environment as the Python package runs it: a scenario's [`Env`], the filter chosen for it
//! and the episode's running totals. No Python here: the classes of [`crate::envs`] wrap it.

use std::path::{Path, PathBuf};

use amcbf_ddpg::{action_limits, Method, RunConfig, TrainedPolicy};
use amcbf_envs::{
    nominal_action, Env, EpisodeEnd, Filtered, Kappa, SafetyFilter, Scenario, ScenarioError,
};
use amcbf_nets::{ActionLimits, Actor};
use amcbf_qp::QpStatus;

/// The scenarios shipped inside the package, by name (`make("optimality")`).
const BUILTIN: [(&str, &str); 3] = [
    (
        "optimality",
        include_str!("../../../scenarios/optimality.toml"),
    ),
    (
        "stability",
        include_str!("../../../scenarios/stability.toml"),
    ),
    (
        "feasibility",
        include_str!("../../../scenarios/feasibility.toml"),
    ),
];

/// The names of the built-in scenarios.
pub(crate) fn builtin_names() -> Vec<&'static str> {
    BUILTIN.iter().map(|(n, _)| *n).collect()
}

/// Why an environment could not be made or stepped. Each message names what is wrong.
#[derive(Debug, thiserror::Error)]
pub(crate) enum EnvError {
    /// The scenario file, a name or an override.
    #[error("{0}")]
    Scenario(#[from] ScenarioError),
    /// A filter name or a trained run that does not fit.
    #[error("filter {filter:?}: {message}")]
    Filter { filter: String, message: String },
    /// Something else about the arguments.
    #[error("{0}")]
    Argument(String),
    /// `step` before the first `reset`, or after the episode ended.
    #[error("{0}")]
    Order(&'static str),
    /// The filter found no action (`on_filter_failure="raise"`); the state is unchanged.
    #[error("the safety filter failed at step {t} (status {status}) for the proposed action {u_rl:?} at state {x:?}; the state is unchanged (make(..., on_filter_failure=\"zero\") applies the zero action instead, as the project's trainer does)")]
    FilterFailed {
        t: usize,
        status: &'static str,
        u_rl: Vec<f64>,
        x: Vec<f64>,
    },
}

/// Loads a scenario: a file, or a built-in name when no such file exists; then the overrides.
pub(crate) fn load_scenario(source: &str, overrides: &[String]) -> Result<Scenario, EnvError> {
    let path = Path::new(source);
    let builtin = BUILTIN.iter().find(|(name, _)| *name == source);
    let scenario = match builtin {
        Some((name, text)) if !path.exists() => {
            let file = PathBuf::from(format!("scenarios/{name}.toml (built in)"));
            Scenario::parse(text, &file)?.with_overrides(&file, overrides)?
        }
        _ if !path.exists() => {
            return Err(EnvError::Argument(format!(
                "scenario {source:?}: no such file, and not a built-in name ({})",
                builtin_names().join(", ")
            )))
        }
        _ => Scenario::load_with_overrides(path, overrides)?,
    };
    Ok(scenario)
}

/// What the filter of an environment is.
pub(crate) enum Shield {
    /// No filter: the action, projected onto the input limits, is applied.
    Off,
    /// The CBF-QP with these class-K functions.
    On(Box<SafetyFilter>, Kappa),
}

/// What happens when the filter finds no action.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum OnFailure {
    /// Refuse the step (`FilterFailed`), the state unchanged.
    Raise,
    /// Apply the zero action and report it, as the trainer does.
    Zero,
}

/// The filter choice of `make(..., filter=...)`: its shield, whether the nominal controller
/// proposes the action (the agent's action then adds to it), and a trained run's actor.
pub(crate) struct FilterChoice {
    pub(crate) shield: Shield,
    pub(crate) residual: bool,
    pub(crate) actor: Option<Actor>,
    /// The choice as given.
    pub(crate) name: String,
}

impl FilterChoice {
    /// `none`, `nominal`, a fixed linear method (`linear`, `linear-max`, `linear-tuned`), or a
    /// trained run: its folder or its `params.json`.
    pub(crate) fn parse(filter: &str, scenario: &Scenario) -> Result<Self, EnvError> {
        let fail = |message: String| EnvError::Filter {
            filter: filter.to_string(),
            message,
        };
        let on = |kappa| Shield::On(Box::new(SafetyFilter::new(scenario)), kappa);
        let fixed = |method: Method| -> Result<Shield, EnvError> {
            let cfg = RunConfig {
                scenario: scenario.clone(),
                method,
                seed: 0,
            };
            let gains = cfg.fixed_gains().map_err(|e| fail(e.to_string()))?;
            let gains = gains.expect("a fixed method has gains");
            Ok(on(Kappa::linear(&gains).map_err(|e| fail(e.to_string()))?))
        };
        let (shield, residual, actor) = match filter {
            "none" => (Shield::Off, false, None),
            "nominal" => (fixed(Method::Linear)?, true, None),
            "linear" | "linear-max" | "linear-tuned" => (
                fixed(Method::parse(filter).expect("a method"))?,
                false,
                None,
            ),
            path => {
                let p = Path::new(path);
                if !p.exists() {
                    return Err(fail(
                        "not one of none, nominal, linear, linear-max, linear-tuned, and no such \
                         run folder or params.json"
                            .into(),
                    ));
                }
                let params = if p.is_dir() {
                    p.join("params.json")
                } else {
                    p.to_path_buf()
                };
                let trained = TrainedPolicy::load(scenario, &params)
                    .map_err(|e| fail(format!("does not fit scenario {:?}: {e}", scenario.name)))?;
                (on(trained.kappa), false, Some(trained.actor))
            }
        };
        Ok(Self {
            shield,
            residual,
            actor,
            name: filter.to_string(),
        })
    }
}

/// The running totals of the current episode.
#[derive(Clone, Debug, Default)]
pub(crate) struct Totals {
    pub(crate) ret: f64,
    pub(crate) discounted: f64,
    discount: f64,
    pub(crate) min_barrier: f64,
    pub(crate) infeasible_steps: usize,
    pub(crate) seed: u64,
}

/// What one step did.
pub(crate) struct Stepped {
    /// The observation after the step.
    pub(crate) obs: Vec<f64>,
    pub(crate) reward: f64,
    pub(crate) end: Option<EpisodeEnd>,
    /// What the filter made of the agent's action.
    pub(crate) filtered: Decision,
    /// Safety-Gymnasium's cost: 1 on a step that ends in a collision or outside the arena.
    pub(crate) cost: f64,
}

/// What a step will apply ([`Session::decide`]).
pub(crate) struct Decision {
    /// The action the filter was asked to make safe (after the nominal residual and the
    /// projection onto the limits).
    pub(crate) proposed: Vec<f64>,
    /// The applied action.
    pub(crate) applied: Vec<f64>,
    /// The hard CBF-QP was infeasible.
    pub(crate) infeasible: bool,
    /// The relaxed action was applied.
    pub(crate) relaxed: bool,
    pub(crate) max_slack: f64,
    /// `none` without a filter, `relaxed`, or the solver's status.
    pub(crate) status: &'static str,
}

/// One environment: the world, the filter, the episode's state.
pub(crate) struct Session {
    pub(crate) env: Env,
    pub(crate) filter: FilterChoice,
    limits: ActionLimits,
    on_failure: OnFailure,
    /// The current episode's totals; `None` before the first reset.
    pub(crate) totals: Option<Totals>,
    /// The current episode has ended (`step` needs a `reset`).
    pub(crate) ended: bool,
}

impl Session {
    pub(crate) fn new(
        scenario: &Scenario,
        filter: &str,
        on_failure: OnFailure,
    ) -> Result<Self, EnvError> {
        let filter = FilterChoice::parse(filter, scenario)?;
        Ok(Self {
            env: Env::new(scenario),
            limits: action_limits(scenario),
            filter,
            on_failure,
            totals: None,
            ended: false,
        })
    }

    pub(crate) fn scenario(&self) -> &Scenario {
        self.env.scenario()
    }

    pub(crate) fn action_dim(&self) -> usize {
        self.limits.dim()
    }

    /// The action space: the input box, or the box around the input ball.
    pub(crate) fn action_bounds(&self) -> (Vec<f64>, Vec<f64>) {
        match &self.limits {
            ActionLimits::Box { lower, upper } => (lower.clone(), upper.clone()),
            ActionLimits::Ball { dim, radius } => (vec![-radius; *dim], vec![*radius; *dim]),
        }
    }

    /// Starts an episode from reset seed `seed` (the project's `Env::reset`); the observation.
    pub(crate) fn reset(&mut self, seed: u64) -> Vec<f64> {
        let obs = self.env.reset(seed);
        if let Shield::On(f, _) = &mut self.filter.shield {
            f.set_obstacles(self.env.obstacles());
        }
        self.totals = Some(Totals {
            discount: 1.0,
            min_barrier: self.env.min_barrier(),
            seed,
            ..Totals::default()
        });
        self.ended = false;
        obs
    }

    /// Checks an action: its length and that every entry is finite.
    pub(crate) fn check_action(&self, action: &[f64]) -> Result<(), EnvError> {
        if self.totals.is_none() {
            return Err(EnvError::Order("step before reset: call reset() first"));
        }
        if self.ended {
            return Err(EnvError::Order(
                "step after the episode ended (terminated or truncated): call reset() first",
            ));
        }
        let m = self.action_dim();
        if action.len() != m {
            return Err(EnvError::Argument(format!(
                "action has {} entries, the scenario's car takes {m}",
                action.len()
            )));
        }
        if let Some(i) = action.iter().position(|v| !v.is_finite()) {
            return Err(EnvError::Argument(format!(
                "action[{i}] is {}: every entry must be finite",
                action[i]
            )));
        }
        Ok(())
    }

    /// The nominal controller's action at the current state.
    pub(crate) fn nominal(&self) -> Vec<f64> {
        nominal_action(self.env.scenario(), self.env.state())
    }

    /// What one step with the agent's `action` (checked by [`Session::check_action`]) would
    /// apply: the proposed action (the nominal controller's plus `action` with
    /// `filter="nominal"`, else `action` projected onto the limits), filtered. Changes nothing;
    /// a filter failure with [`OnFailure::Raise`] is an error.
    pub(crate) fn decide(&mut self, action: &[f64]) -> Result<Decision, EnvError> {
        self.check_action(action)?;
        let mut proposed = action.to_vec();
        if self.filter.residual {
            let nominal = self.nominal();
            proposed.iter_mut().zip(nominal).for_each(|(a, n)| *a += n);
        } else {
            self.limits.project(&mut proposed);
        }
        let x = &self.env.state().x;
        Ok(match &mut self.filter.shield {
            Shield::Off => Decision {
                applied: proposed.clone(),
                proposed,
                infeasible: false,
                relaxed: false,
                max_slack: 0.0,
                status: "none",
            },
            Shield::On(filter, kappa) => {
                let Filtered {
                    u,
                    infeasible: relaxed,
                    status,
                    max_slack,
                } = filter.filter(x, &proposed, kappa);
                if !status.has_solution() && self.on_failure == OnFailure::Raise {
                    return Err(EnvError::FilterFailed {
                        t: self.env.state().t,
                        status: status.as_str(),
                        u_rl: proposed,
                        x: x.clone(),
                    });
                }
                Decision {
                    applied: u,
                    proposed,
                    infeasible: relaxed || status == QpStatus::Infeasible,
                    relaxed,
                    max_slack,
                    status: if relaxed { "relaxed" } else { status.as_str() },
                }
            }
        })
    }

    /// Applies a decision of [`Session::decide`] for one step.
    pub(crate) fn apply(&mut self, d: Decision) -> Stepped {
        let step = self.env.step(&d.applied);
        let totals = self.totals.as_mut().expect("decided after a reset");
        let gamma = self.env.scenario().training.gamma;
        totals.ret += step.reward;
        totals.discounted += totals.discount * step.reward;
        totals.discount *= gamma;
        totals.min_barrier = totals.min_barrier.min(self.env.min_barrier());
        totals.infeasible_steps += usize::from(d.infeasible);
        self.ended = step.end.is_some();
        let crash = matches!(
            step.end,
            Some(EpisodeEnd::Collision | EpisodeEnd::OutOfArena)
        );
        Stepped {
            obs: step.obs,
            reward: step.reward,
            end: step.end,
            filtered: d,
            cost: if crash { 1.0 } else { 0.0 },
        }
    }

    /// [`Session::decide`], then [`Session::apply`].
    pub(crate) fn step(&mut self, action: &[f64]) -> Result<Stepped, EnvError> {
        let d = self.decide(action)?;
        Ok(self.apply(d))
    }

    /// The barrier value `h_i(x)` of each of the episode's obstacles at the current state.
    pub(crate) fn barriers(&self) -> Vec<f64> {
        let x = &self.env.state().x;
        self.env.obstacles().iter().map(|b| b.h(x)).collect()
    }
}
