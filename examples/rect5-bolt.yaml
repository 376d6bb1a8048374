# rect5 on Bolt boards: the paper's five-DOF pair with a Bolt-like quadratic thrust curve (docs/actuators.md)
name: rect5-bolt
defaults:
  board: bolt
  motor:
    thrust_curve: [0.0, 0.25, 0.75]
modules:
  - {name: m1, position: [0.0, 0.0], tilt: {pitch: 30}}
  - {name: m2, position: [-0.12, 0.0], tilt: {pitch: -30}}
