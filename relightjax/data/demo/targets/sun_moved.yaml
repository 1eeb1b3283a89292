ambient: [0.6, 0.7, 0.9]
lights:
- type: sun
  direction: [0.749402818601065, -0.16058631827165679, 0.6423452730866271]
  irradiance: [3.0, 2.9, 2.7]
  angular_diameter_deg: 0.53
