# Circuit de la Sarthe (Le Mans), 24-hour layout, 13,626 m: an approximation from public facts,
# authored for lap_planner as straights and arcs.
#
# Facts used (public): the official lap length of 13.626 km (layout since 2018) and the sequence
# and names of the corners, from the Automobile Club de l'Ouest circuit map and the Wikipedia
# article "Circuit de la Sarthe"; the Ligne Droite des Hunaudieres (Mulsanne straight) is about
# 6 km long and split into three parts of roughly 2 km by two chicanes (since 1990).
# Radii, angles and straight lengths are our own estimates; corner positions were cross-checked
# against the distances between corners of a public GPS centreline (zaggyai/track_data, MIT).
# The circuit runs clockwise; net heading change of the segments is -365 deg (not forced to
# close exactly: only curvature over distance enters the lap-time problem).
name: le_mans
length_m: 13626
segments:
  - {name: pit straight, type: straight, length_m: 480}
  - {name: Dunlop curve, type: arc, radius_m: 180, angle_deg: 60, direction: right}
  - {type: straight, length_m: 190, grade_pct: 4}
  - {name: Dunlop chicane, type: arc, radius_m: 40, angle_deg: 45, direction: left}
  - {type: arc, radius_m: 40, angle_deg: 60, direction: right}
  - {type: straight, length_m: 260, grade_pct: -3}
  - {name: Esses de la Foret, type: arc, radius_m: 60, angle_deg: 70, direction: left}
  - {type: straight, length_m: 60}
  - {type: arc, radius_m: 60, angle_deg: 80, direction: right}
  - {type: straight, length_m: 250}
  - {name: Tertre Rouge, type: arc, radius_m: 90, angle_deg: 95, direction: right}
  - {name: Hunaudieres 1, type: straight, length_m: 1950}
  - {name: Playstation chicane, type: arc, radius_m: 25, angle_deg: 60, direction: right}
  - {type: arc, radius_m: 25, angle_deg: 120, direction: left}
  - {type: arc, radius_m: 25, angle_deg: 60, direction: right}
  - {name: Hunaudieres 2, type: straight, length_m: 1800}
  - {name: Michelin chicane, type: arc, radius_m: 25, angle_deg: 60, direction: left}
  - {type: arc, radius_m: 25, angle_deg: 120, direction: right}
  - {type: arc, radius_m: 25, angle_deg: 60, direction: left}
  - {name: Hunaudieres 3, type: straight, length_m: 1400}
  - {name: Mulsanne kink, type: arc, radius_m: 600, angle_deg: 20, direction: right}
  - {type: straight, length_m: 420}
  - {name: Mulsanne corner, type: arc, radius_m: 25, angle_deg: 90, direction: right}
  - {type: straight, length_m: 950}
  - {name: kink before Indianapolis, type: arc, radius_m: 400, angle_deg: 15, direction: left}
  - {type: straight, length_m: 750}
  - {name: Indianapolis, type: arc, radius_m: 150, angle_deg: 30, direction: left}
  - {type: arc, radius_m: 35, angle_deg: 100, direction: right}
  - {type: straight, length_m: 400}
  - {name: Arnage, type: arc, radius_m: 25, angle_deg: 90, direction: right}
  - {type: straight, length_m: 1200}
  - {name: Porsche curves, type: arc, radius_m: 120, angle_deg: 70, direction: right}
  - {type: arc, radius_m: 150, angle_deg: 80, direction: left}
  - {type: straight, length_m: 120}
  - {type: arc, radius_m: 200, angle_deg: 60, direction: right}
  - {type: arc, radius_m: 130, angle_deg: 70, direction: left}
  - {type: straight, length_m: 150}
  - {name: Corvette curve, type: arc, radius_m: 100, angle_deg: 60, direction: left}
  - {type: straight, length_m: 300}
  - {name: Ford chicane 1, type: arc, radius_m: 30, angle_deg: 70, direction: right}
  - {type: arc, radius_m: 30, angle_deg: 80, direction: left}
  - {type: straight, length_m: 60}
  - {name: Ford chicane 2, type: arc, radius_m: 30, angle_deg: 70, direction: left}
  - {type: arc, radius_m: 30, angle_deg: 90, direction: right}
  - {name: pit straight to the line, type: straight, length_m: 584.8}
