ambient: [0.05, 0.05, 0.06]
lights:
- type: point
  position: [0.0, -0.3, 1.0]
  intensity: [4.0, 3.8, 3.4]
