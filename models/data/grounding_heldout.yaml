# Held-out grounding set: written after the bundled set (grounding_set.yaml) and never used to
# choose anything (no threshold, default or backend was tuned on it). Same items, same kinds:
# "direct" names the goal (or a plain synonym / its look), "indirect" a use, a property or an
# association. Report gate and instruction-evaluation figures on these; the bundled set is the
# tuning (validation) set.
items:
  - {name: cat, description: a tabby cat}
  - {name: coffee cup, description: a cup of espresso on a saucer}
  - {name: rocket, description: a rocket on its launch pad}
  - {name: astronaut, description: an astronaut in a spacesuit}
  - {name: motorcycle, description: a red motorcycle}
  - {name: camera, description: a photographer with a camera on a tripod}
  - {name: coins, description: a collection of old coins}
  - {name: blue gift box, description: a blue present wrapped with a silver ribbon}
  - {name: horse, description: a horse (silhouette)}
  - {name: moon, description: the surface of the moon}
examples:
  - {instruction: move to the cat photo, item: cat, kind: direct}
  - {instruction: hover in front of the striped cat, item: cat, kind: direct}
  - {instruction: go where the house pet that naps in the sun is, item: cat, kind: indirect}
  - {instruction: fly to the one that would knock a glass off the table, item: cat, kind: indirect}
  - {instruction: fly over to the espresso cup, item: coffee cup, kind: direct}
  - {instruction: go to the small cup of coffee, item: coffee cup, kind: direct}
  - {instruction: take me where I can wake up with a hot drink, item: coffee cup, kind: indirect}
  - {instruction: head to the thing a barista would hand you, item: coffee cup, kind: indirect}
  - {instruction: fly to the rocket on the pad, item: rocket, kind: direct}
  - {instruction: approach the launch vehicle, item: rocket, kind: direct}
  - {instruction: go to what lifts satellites into orbit, item: rocket, kind: indirect}
  - {instruction: fly toward the thing that counts down before it leaves, item: rocket, kind: indirect}
  - {instruction: go to the spaceman, item: astronaut, kind: direct}
  - {instruction: fly to the person in the space suit, item: astronaut, kind: direct}
  - {instruction: head to the one who floats around the space station, item: astronaut, kind: indirect}
  - {instruction: go to whoever trained for years to leave the planet, item: astronaut, kind: indirect}
  - {instruction: fly to the red motorbike, item: motorcycle, kind: direct}
  - {instruction: go over to the motorcycle, item: motorcycle, kind: direct}
  - {instruction: take us to the ride with two wheels and an engine, item: motorcycle, kind: indirect}
  - {instruction: go to what a biker rides on the highway, item: motorcycle, kind: indirect}
  - {instruction: fly to the camera on its tripod, item: camera, kind: direct}
  - {instruction: go to the photographer, item: camera, kind: direct}
  - {instruction: head to the thing that takes pictures, item: camera, kind: indirect}
  - {instruction: go where you would capture a portrait, item: camera, kind: indirect}
  - {instruction: fly to the old coins, item: coins, kind: direct}
  - {instruction: go to the pile of coins, item: coins, kind: direct}
  - {instruction: head to the collector's money, item: coins, kind: indirect}
  - {instruction: fly to what a numismatist would study, item: coins, kind: indirect}
  - {instruction: fly to the blue present, item: blue gift box, kind: direct}
  - {instruction: go to the gift box with the ribbon, item: blue gift box, kind: direct}
  - {instruction: go where the birthday surprise is, item: blue gift box, kind: indirect}
  - {instruction: head to the thing you unwrap on a holiday morning, item: blue gift box, kind: indirect}
  - {instruction: fly to the horse, item: horse, kind: direct}
  - {instruction: go to the silhouette of the horse, item: horse, kind: direct}
  - {instruction: go to the animal you can saddle and ride, item: horse, kind: indirect}
  - {instruction: fly toward the one that gallops and neighs, item: horse, kind: indirect}
  - {instruction: fly to the moon picture, item: moon, kind: direct}
  - {instruction: go to the lunar surface, item: moon, kind: direct}
  - {instruction: head to the grey world covered in craters, item: moon, kind: indirect}
  - {instruction: go to what wolves howl at, item: moon, kind: indirect}
