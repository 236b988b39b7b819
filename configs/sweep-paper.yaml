# How robust is the paper's formation? Its scenario (configs/paper.yaml) over an unknown payload
# of +-30 %, a steady wind of 0-5 m/s from the west and a link delay of 0-60 ms each way, flown
# by the in-process engine with the link as quadlink fly meets it (prediction over the loop).
# Run it with:  quadlink sweep --config configs/sweep-paper.yaml --out runs/sweep-paper
sweep:
  config: paper.yaml
  vary:
    payload: [0.7, 1.3]          # mass and inertia times this; the controllers are not told
    wind_speed_m_s: [0, 5]       # from wind_from_deg (default 270: the west)
    delay_s: [0, 0.06]           # one way, each direction
  samples: 200
  sampling: lhs
  seed: 1
  tolerance: {steady_m: 0.01, peak_m: 0.25}
