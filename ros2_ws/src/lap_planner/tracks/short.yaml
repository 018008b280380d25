# A short (3,000 m) clockwise test circuit authored for lap_planner's fast tests: one long
# straight, a hairpin, a chicane and fast and slow corners. Fictional; no source.
name: short
length_m: 3000
segments:
  - {type: straight, length_m: 700}
  - {name: turn 1, type: arc, radius_m: 30, angle_deg: 90, direction: right}
  - {type: straight, length_m: 350}
  - {name: turn 2, type: arc, radius_m: 80, angle_deg: 60, direction: right}
  - {name: turn 3, type: arc, radius_m: 60, angle_deg: 60, direction: left}
  - {type: straight, length_m: 450}
  - {name: hairpin, type: arc, radius_m: 20, angle_deg: 150, direction: right}
  - {type: straight, length_m: 300, grade_pct: 2}
  - {name: turn 5, type: arc, radius_m: 100, angle_deg: 45, direction: left}
  - {name: turn 6, type: arc, radius_m: 45, angle_deg: 135, direction: right}
  - {type: straight, length_m: 400, grade_pct: -2}
  - {name: turn 7, type: arc, radius_m: 120, angle_deg: 30, direction: right}
  - {type: straight, length_m: 306.5}
