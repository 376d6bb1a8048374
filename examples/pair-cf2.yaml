# two light R-modules on CF2 boards: battery compensation, so the curve is linear to THRUST_MAX = 0.12 N (docs/actuators.md)
name: pair-cf2
defaults:
  board: cf2                        # max_thrust 0.12 N and idle THRUST_MIN / THRUST_MAX follow from it
  mass: 0.025                       # kg: a CF2 lifts about 30 g per module with these tilts
modules:
  - {name: a, position: [0.0, 0.0], tilt: {pitch: -30}}
  - {name: b, position: [-0.12, 0.0], tilt: {pitch: 30}}
