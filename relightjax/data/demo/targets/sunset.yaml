ambient: [0.25, 0.25, 0.35]
lights:
- type: sun
  direction: [-0.8615356533188822, -0.4561071105805847, 0.22298569850606362]
  irradiance: [2.6, 1.5, 0.6]
  angular_diameter_deg: 0.53
