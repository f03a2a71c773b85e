# navsim_like full preset: navtrain 20 seeds x 10 snapshots per scenario type; the gate's split navval 30 seeds x
# 5 snapshots (more rollouts, fewer correlated snapshots); navtest 6 seeds x 10 snapshots; fast 60 and slow 40
# epochs, 2 RL rounds. Results in docs/navsim_like.md ("Full-preset results").
benchmark:
  name: navsim_like
  options:
    preset: full
