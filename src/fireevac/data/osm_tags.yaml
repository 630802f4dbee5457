# The default tag table of `fireevac import-osm` (documented in docs/osm.md).
#
# Each rule turns the OpenStreetMap objects it matches into one terrain of the
# paper's table (spec section 1):
#   open  '.'  streets, squares, open land        every agent may enter and see
#   I     '#'  buildings, water                   no one but the HLR enters, no one sees through
#   II    'T'  trees, woods, roofs                the LLR and the evacuee enter and see, the HLR sees nothing
#   III   'A'  narrow alleys, covered footways    the evacuee enters, the LLR only sees in
#   IV    'I'  enclosed public indoor spaces      the evacuee enters, no drone enters or sees
# A cell no rule covers is `default`.  Rules are painted in order of `layer`
# (low first; a higher layer paints over a lower one; within a layer the later
# rule paints over the earlier), so the order below is: land cover, water,
# roads, trees, buildings, alleys, indoor spaces.
#
# Keys of a rule:
#   name      what it is, for the import report
#   geometry  area (closed ways and multipolygon relations, assembled by osmium),
#             line (ways, drawn as a band `width` metres wide) or point (nodes,
#             drawn as a disc `width` metres across)
#   tags      every key must match: a value, a list of values, or "*" (any value but "no")
#   not       the rule does not match if any of these matches (same forms)
#   terrain   open, I, II, III or IV
#   layer     painting order (integer)
#   width     lines and points only: metres; an object's own width tag (lines) or
#             diameter_crown tag (points, in metres) is used when present
#   narrower_than  lines only, optional: the rule matches only ways whose width tag
#             says they are narrower than this (metres); ways without a width tag do not match
# A band or disc is never drawn narrower than the importer's minimum (1.5 cells
# for lines, 1.5 cells across for points), so a drawn line is always
# 4-connected and a drawn tree always covers a cell.
default: open
rules:
  # --- land cover ------------------------------------------------------------
  - name: wood
    geometry: area
    tags: {natural: [wood, scrub]}
    terrain: II
    layer: 10
  - name: forest
    geometry: area
    tags: {landuse: [forest, orchard]}
    terrain: II
    layer: 10
  - name: park with canopy
    geometry: area
    tags: {leisure: [park, garden], leaf_type: "*"}
    terrain: II
    layer: 10
  # --- water: impassable, like Type I (the only terrain the evacuee cannot enter) ---
  - name: water
    geometry: area
    tags: {natural: water}
    terrain: I
    layer: 15
  - name: water
    geometry: area
    tags: {waterway: [riverbank, dock]}
    terrain: I
    layer: 15
  - name: water
    geometry: area
    tags: {landuse: [basin, reservoir]}
    terrain: I
    layer: 15
  - name: river
    geometry: line
    tags: {waterway: [river, canal]}
    not: {tunnel: "*"}
    terrain: I
    layer: 15
    width: 10
  # --- roads, squares, paths: open ground (over woods and water: bridges) ------
  - name: pedestrian area
    geometry: area
    tags: {highway: [pedestrian, footway, service, living_street], area: "yes"}
    terrain: open
    layer: 20
  - name: road area
    geometry: area
    tags: {"area:highway": "*"}
    terrain: open
    layer: 20
  - name: square
    geometry: area
    tags: {place: square}
    terrain: open
    layer: 20
  - name: major road
    geometry: line
    tags: {highway: [motorway, trunk, primary, secondary, motorway_link, trunk_link, primary_link, secondary_link]}
    not: {tunnel: "*", covered: "*", area: "yes"}
    terrain: open
    layer: 20
    width: 12
  - name: minor road
    geometry: line
    tags: {highway: [tertiary, tertiary_link, unclassified, residential, living_street, pedestrian, road]}
    not: {tunnel: "*", covered: "*", area: "yes"}
    terrain: open
    layer: 20
    width: 7
  - name: service road
    geometry: line
    tags: {highway: [service, track]}
    not: {tunnel: "*", covered: "*", area: "yes", service: alley}
    terrain: open
    layer: 20
    width: 4
  - name: footway
    geometry: line
    tags: {highway: [footway, path, cycleway, steps, bridleway]}
    not: {tunnel: "*", covered: "*", area: "yes"}
    terrain: open
    layer: 20
    width: 2.5
  # --- trees: Type II (canopy hides the ground from the HLR) ----------------
  - name: tree row
    geometry: line
    tags: {natural: tree_row}
    terrain: II
    layer: 30
    width: 5
  - name: tree
    geometry: point
    tags: {natural: tree}
    terrain: II
    layer: 30
    width: 5
  - name: roof
    geometry: area
    tags: {building: roof}
    terrain: II
    layer: 35
  # --- buildings and walls: Type I -----------------------------------------
  - name: building
    geometry: area
    tags: {building: "*"}
    not: {building: roof, location: [underground, underwater], parking: underground}
    terrain: I
    layer: 40
  - name: wall
    geometry: line
    tags: {barrier: [wall, city_wall]}
    terrain: I
    layer: 40
    width: 0.5
  # --- narrow alleys and covered footways: Type III (over buildings) -----------
  - name: service alley
    geometry: line
    tags: {highway: service, service: alley}
    not: {tunnel: ["yes", culvert], area: "yes"}
    terrain: III
    layer: 50
    width: 3
  - name: covered footway
    geometry: line
    tags: {highway: [footway, path, cycleway, steps, pedestrian], covered: "yes"}
    not: {tunnel: "*", indoor: "*"}
    terrain: III
    layer: 50
    width: 2.5
  - name: very narrow footway
    geometry: line
    tags: {highway: [footway, path, steps]}
    not: {tunnel: "*", area: "yes"}
    narrower_than: 1.5
    terrain: III
    layer: 50
    width: 1.5
  # --- enclosed public indoor spaces: Type IV (over buildings) -----------------
  - name: shopping centre
    geometry: area
    tags: {shop: [mall, department_store]}
    not: {location: underground}
    terrain: IV
    layer: 60
  - name: station hall
    geometry: area
    tags: {building: [train_station, transportation]}
    terrain: IV
    layer: 60
  - name: covered market
    geometry: area
    tags: {amenity: marketplace, building: "*"}
    terrain: IV
    layer: 60
  - name: covered market
    geometry: area
    tags: {building: market}
    terrain: IV
    layer: 60
  - name: indoor area
    geometry: area
    tags: {indoor: [area, corridor, room]}
    not: {level: ["-1", "-2", "-3"]}
    terrain: IV
    layer: 60
  - name: building passage
    geometry: line
    tags: {highway: "*", tunnel: building_passage}
    terrain: IV
    layer: 60
    width: 3
  - name: indoor corridor
    geometry: line
    tags: {highway: corridor}
    not: {level: ["-1", "-2", "-3"], tunnel: ["yes"]}
    terrain: IV
    layer: 60
    width: 3
  - name: covered passage
    geometry: line
    tags: {highway: [footway, pedestrian, corridor], covered: "yes", indoor: "*"}
    terrain: IV
    layer: 60
    width: 3
