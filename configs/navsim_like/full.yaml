# navsim_like full preset: 20 / 6 / 6 seeds per scenario type (navtrain / navval / navtest, 10 snapshots per
# rollout), fast 60 and slow 40 epochs, 2 RL rounds. Results in docs/navsim_like.md ("Full-preset results").
benchmark:
  name: navsim_like
  options:
    preset: full
