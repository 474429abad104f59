# SemanticKITTI label configuration (the public dev kit's data format, written out here).
#   labels:           raw label id (lower 16 bits of a .label entry) -> name
#   color_map:        raw label id -> colour, BGR order as in the dev kit
#   learning_map:     raw label id -> training id 0..19 (0 = ignored in training and evaluation)
#   learning_map_inv: training id -> raw label id written into prediction files
#   learning_ignore:  training id -> excluded from the loss and the mean IoU
#   class_names:      training ids in order
name: semantic-kitti
labels:
  0: unlabeled
  1: outlier
  10: car
  11: bicycle
  13: bus
  15: motorcycle
  16: on-rails
  18: truck
  20: other-vehicle
  30: person
  31: bicyclist
  32: motorcyclist
  40: road
  44: parking
  48: sidewalk
  49: other-ground
  50: building
  51: fence
  52: other-structure
  60: lane-marking
  70: vegetation
  71: trunk
  72: terrain
  80: pole
  81: traffic-sign
  99: other-object
  252: moving-car
  253: moving-bicyclist
  254: moving-person
  255: moving-motorcyclist
  256: moving-on-rails
  257: moving-bus
  258: moving-truck
  259: moving-other-vehicle
color_map:  # BGR
  0: [0, 0, 0]
  1: [0, 0, 255]
  10: [245, 150, 100]
  11: [245, 230, 100]
  13: [250, 80, 100]
  15: [150, 60, 30]
  16: [255, 0, 0]
  18: [180, 30, 80]
  20: [255, 0, 0]
  30: [30, 30, 255]
  31: [200, 40, 255]
  32: [90, 30, 150]
  40: [255, 0, 255]
  44: [255, 150, 255]
  48: [75, 0, 75]
  49: [75, 0, 175]
  50: [0, 200, 255]
  51: [50, 120, 255]
  52: [0, 150, 255]
  60: [170, 255, 150]
  70: [0, 175, 0]
  71: [0, 60, 135]
  72: [80, 240, 150]
  80: [150, 240, 255]
  81: [0, 0, 255]
  99: [255, 255, 50]
  252: [245, 150, 100]
  253: [200, 40, 255]
  254: [30, 30, 255]
  255: [90, 30, 150]
  256: [255, 0, 0]
  257: [250, 80, 100]
  258: [180, 30, 80]
  259: [255, 0, 0]
learning_map:
  0: 0      # unlabeled
  1: 0      # outlier -> unlabeled
  10: 1     # car
  11: 2     # bicycle
  13: 5     # bus -> other-vehicle
  15: 3     # motorcycle
  16: 5     # on-rails -> other-vehicle
  18: 4     # truck
  20: 5     # other-vehicle
  30: 6     # person
  31: 7     # bicyclist
  32: 8     # motorcyclist
  40: 9     # road
  44: 10    # parking
  48: 11    # sidewalk
  49: 12    # other-ground
  50: 13    # building
  51: 14    # fence
  52: 0     # other-structure -> unlabeled
  60: 9     # lane-marking -> road
  70: 15    # vegetation
  71: 16    # trunk
  72: 17    # terrain
  80: 18    # pole
  81: 19    # traffic-sign
  99: 0     # other-object -> unlabeled
  252: 1    # moving-car -> car
  253: 7    # moving-bicyclist -> bicyclist
  254: 6    # moving-person -> person
  255: 8    # moving-motorcyclist -> motorcyclist
  256: 5    # moving-on-rails -> other-vehicle
  257: 5    # moving-bus -> other-vehicle
  258: 4    # moving-truck -> truck
  259: 5    # moving-other-vehicle -> other-vehicle
learning_map_inv:
  0: 0
  1: 10
  2: 11
  3: 15
  4: 18
  5: 20
  6: 30
  7: 31
  8: 32
  9: 40
  10: 44
  11: 48
  12: 49
  13: 50
  14: 51
  15: 70
  16: 71
  17: 72
  18: 80
  19: 81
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
  15: false
  16: false
  17: false
  18: false
  19: false
class_names: [unlabeled, car, bicycle, motorcycle, truck, other-vehicle, person, bicyclist,
  motorcyclist, road, parking, sidewalk, other-ground, building, fence, vegetation, trunk,
  terrain, pole, traffic-sign]
