# CVaRPlanner arguments: risk-aware MPC (Eq. 2, 9-12). Smaller than the paper (N=500, G=5, H=5,
# M=10: experiment/paper_*) so that the default run finishes in minutes on a laptop CPU.
name: cvar
planning_horizon: 5
optim_steps: 5
num_candidates: 200
num_particles: 10
alpha: 0.05
optimizer: cmaes
risk_measure: gaussian_cvar
discount: 0.95
num_samples: 1
solution: null             # null: final mean for CMA-ES/CEM, best candidate for random shooting
box_handling: null         # null: squash (unbounded search scored at the clip onto the box), project for random_shooting
shift_warm_start: true
warm_start_advance_state: true
warm_start_num_samples: 5
initial_spread: null
