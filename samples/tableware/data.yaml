# Six real tableware photos with hand-drawn boxes (a few of tableware-real's val images).
# Both splits point at the same six images: this is a smoke-test set, not a benchmark.
# Source and license (CC BY 4.0): ATTRIBUTION.md.
path: .
train: images
val: images
names:
  0: bowl
  1: fork
  2: glass
  3: knife
  4: plate
  5: spoon
  6: cup
  7: pot
shapes:
  0: circle
  1: irregular
  2: circle
  3: irregular
  4: circle
  5: irregular
  6: circle
  7: circle
