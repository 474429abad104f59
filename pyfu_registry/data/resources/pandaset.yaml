# PandaSet semantic segmentation labels (ids 1..42 of the data set's classes.json) grouped into
# the 14 classes the PyFu paper evaluates on, plus 0 = ignore. Same keys as semantic-kitti.yaml.
#
# The paper does not publish its grouping; this one is our documented choice:
# * Weather and sensor artefacts (smoke, exhaust, spray or rain, reflection) and animals have no
#   stable geometry or appearance in either sensor -> ignore (0), as is the stray id 0 that
#   appears in a few PandaSet annotations.
# * Road markings (lane line, stop line, other) and driveways are drivable surface -> road, as
#   SemanticKITTI folds lane-marking into road.
# * Ground (unpaved, grass, soil) -> terrain.
# * Vehicles follow SemanticKITTI's definitions: pickup trucks, medium-sized trucks and semi-trucks
#   -> truck; buses, trains, trolleys, trams, emergency, construction and uncommon vehicles,
#   pedicabs and towed objects -> other-vehicle; motorized scooters -> motorcycle; personal
#   mobility devices -> bicycle (small, human-propelled or light two-wheelers).
# * Pedestrians with or without an object -> person (PandaSet labels no riders separately).
# * Road barriers, temporary construction barriers, pylons and cones -> road-barriers (all of
#   them delimit the drivable space).
# * Signs and construction signs -> traffic-sign.
# * Rolling containers and other static objects -> background.
# Training ids: class_names below, in order.
name: pandaset
labels:
  0: unlabeled
  1: Smoke
  2: Exhaust
  3: Spray or rain
  4: Reflection
  5: Vegetation
  6: Ground
  7: Road
  8: Lane Line Marking
  9: Stop Line Marking
  10: Other Road Marking
  11: Sidewalk
  12: Driveway
  13: Car
  14: Pickup Truck
  15: Medium-sized Truck
  16: Semi-truck
  17: Towed Object
  18: Motorcycle
  19: Other Vehicle - Construction Vehicle
  20: Other Vehicle - Uncommon
  21: Other Vehicle - Pedicab
  22: Emergency Vehicle
  23: Bus
  24: Personal Mobility Device
  25: Motorized Scooter
  26: Bicycle
  27: Train
  28: Trolley
  29: Tram / Subway
  30: Pedestrian
  31: Pedestrian with Object
  32: Animals - Bird
  33: Animals - Other
  34: Pylons
  35: Road Barriers
  36: Signs
  37: Cones
  38: Construction Signs
  39: Temporary Construction Barriers
  40: Rolling Containers
  41: Building
  42: Other Static Object
learning_map:
  0: 0
  1: 0
  2: 0
  3: 0
  4: 0
  5: 11    # vegetation
  6: 12    # terrain
  7: 7     # road
  8: 7
  9: 7
  10: 7
  11: 9    # sidewalk
  12: 7
  13: 1    # car
  14: 4    # truck
  15: 4
  16: 4
  17: 5    # other-vehicle
  18: 3    # motorcycle
  19: 5
  20: 5
  21: 5
  22: 5
  23: 5
  24: 2    # bicycle
  25: 3
  26: 2
  27: 5
  28: 5
  29: 5
  30: 6    # person
  31: 6
  32: 0
  33: 0
  34: 8    # road-barriers
  35: 8
  36: 14   # traffic-sign
  37: 8
  38: 14
  39: 8
  40: 13   # background
  41: 10   # building
  42: 13
learning_map_inv:
  0: 0
  1: 13
  2: 26
  3: 18
  4: 15
  5: 20
  6: 30
  7: 7
  8: 35
  9: 11
  10: 41
  11: 5
  12: 6
  13: 42
  14: 36
learning_ignore:
  0: true
  1: false
  2: false
  3: false
  4: false
  5: false
  6: false
  7: false
  8: false
  9: false
  10: false
  11: false
  12: false
  13: false
  14: false
# BGR, per raw id, chosen to echo the SemanticKITTI palette of the grouped class.
color_map:
  0: [0, 0, 0]
  1: [0, 0, 0]
  2: [0, 0, 0]
  3: [0, 0, 0]
  4: [0, 0, 0]
  5: [0, 175, 0]
  6: [80, 240, 150]
  7: [255, 0, 255]
  8: [255, 0, 255]
  9: [255, 0, 255]
  10: [255, 0, 255]
  11: [75, 0, 75]
  12: [255, 0, 255]
  13: [245, 150, 100]
  14: [180, 30, 80]
  15: [180, 30, 80]
  16: [180, 30, 80]
  17: [255, 0, 0]
  18: [150, 60, 30]
  19: [255, 0, 0]
  20: [255, 0, 0]
  21: [255, 0, 0]
  22: [255, 0, 0]
  23: [255, 0, 0]
  24: [245, 230, 100]
  25: [150, 60, 30]
  26: [245, 230, 100]
  27: [255, 0, 0]
  28: [255, 0, 0]
  29: [255, 0, 0]
  30: [30, 30, 255]
  31: [30, 30, 255]
  32: [0, 0, 0]
  33: [0, 0, 0]
  34: [50, 120, 255]
  35: [50, 120, 255]
  36: [0, 0, 255]
  37: [50, 120, 255]
  38: [0, 0, 255]
  39: [50, 120, 255]
  40: [255, 255, 50]
  41: [0, 200, 255]
  42: [255, 255, 50]
class_names: [unlabeled, car, bicycle, motorcycle, truck, other-vehicle, person, road,
  road-barriers, sidewalk, building, vegetation, terrain, background, traffic-sign]
