# rect6 on Bolt boards: the paper's six-DOF structure with a Bolt-like quadratic thrust curve (docs/actuators.md)
name: rect6-bolt
defaults:
  board: bolt                       # brushless ESCs, no battery compensation, idle 7000 / 65535 while armed
  motor:
    thrust_curve: [0.0, 0.25, 0.75] # N at the command u: measure yours with hmodquad motor-fit
modules:
  - {name: m1, position: [0.0, 0.0], tilt: {pitch: 30}}
  - {name: m2, position: [-0.12, -0.12], tilt: {pitch: -30}}
  - {name: m3, position: [-0.12, 0.0], tilt: {roll: 30}}
  - {name: m4, position: [0.0, -0.12], tilt: {roll: -30}}
