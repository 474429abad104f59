# Cityscapes label ids (as stored in KITTI semantic segmentation benchmark label PNGs) mapped to
# the 19 Cityscapes training classes shifted by one: 0 = ignore, 1..19 = train id + 1.
# Same keys as semantic-kitti.yaml; colour_map is BGR (the Cityscapes palette, reordered).
name: cityscapes
labels:
  0: unlabeled
  1: ego vehicle
  2: rectification border
  3: out of roi
  4: static
  5: dynamic
  6: ground
  7: road
  8: sidewalk
  9: parking
  10: rail track
  11: building
  12: wall
  13: fence
  14: guard rail
  15: bridge
  16: tunnel
  17: pole
  18: polegroup
  19: traffic light
  20: traffic sign
  21: vegetation
  22: terrain
  23: sky
  24: person
  25: rider
  26: car
  27: truck
  28: bus
  29: caravan
  30: trailer
  31: train
  32: motorcycle
  33: bicycle
learning_map:
  0: 0
  1: 0
  2: 0
  3: 0
  4: 0
  5: 0
  6: 0
  7: 1
  8: 2
  9: 0
  10: 0
  11: 3
  12: 4
  13: 5
  14: 0
  15: 0
  16: 0
  17: 6
  18: 0
  19: 7
  20: 8
  21: 9
  22: 10
  23: 11
  24: 12
  25: 13
  26: 14
  27: 15
  28: 16
  29: 0
  30: 0
  31: 17
  32: 18
  33: 19
learning_map_inv: {0: 0, 1: 7, 2: 8, 3: 11, 4: 12, 5: 13, 6: 17, 7: 19, 8: 20, 9: 21, 10: 22,
  11: 23, 12: 24, 13: 25, 14: 26, 15: 27, 16: 28, 17: 31, 18: 32, 19: 33}
learning_ignore: {0: true}
color_map:
  0: [0, 0, 0]
  7: [128, 64, 128]
  8: [232, 35, 244]
  11: [70, 70, 70]
  12: [156, 102, 102]
  13: [153, 153, 190]
  17: [153, 153, 153]
  19: [30, 170, 250]
  20: [0, 220, 220]
  21: [35, 142, 107]
  22: [152, 251, 152]
  23: [180, 130, 70]
  24: [60, 20, 220]
  25: [0, 0, 255]
  26: [142, 0, 0]
  27: [70, 0, 0]
  28: [100, 60, 0]
  31: [100, 80, 0]
  32: [230, 0, 0]
  33: [32, 11, 119]
class_names: [unlabeled, road, sidewalk, building, wall, fence, pole, traffic-light, traffic-sign,
  vegetation, terrain, sky, person, rider, car, truck, bus, train, motorcycle, bicycle]
