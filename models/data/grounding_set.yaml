# Bundled grounding set for the instruction encoder (issue 3).
# "direct": the instruction names the goal (or a plain synonym / its look).
# "indirect": it names a use, a property or an association, never the item itself.
# Items and descriptions match models.instruction.DEFAULT_ITEMS (the first five are the SITL
# world's goal panels). Written to resemble what an operator would say on the radio.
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
  # cat
  - {instruction: fly to the cat, item: cat, kind: direct}
  - {instruction: go to the tabby cat please, item: cat, kind: direct}
  - {instruction: take us over to the cat picture, item: cat, kind: direct}
  - {instruction: approach the kitty and hover there, item: cat, kind: direct}
  - {instruction: go to the animal that purrs, item: cat, kind: indirect}
  - {instruction: fly to the pet that chases mice, item: cat, kind: indirect}
  - {instruction: find the furry one with whiskers that meows, item: cat, kind: indirect}
  - {instruction: head toward the creature that goes crazy for catnip, item: cat, kind: indirect}
  # coffee cup
  - {instruction: fly to the coffee cup, item: coffee cup, kind: direct}
  - {instruction: go to the cup of espresso, item: coffee cup, kind: direct}
  - {instruction: head over to the coffee on the saucer, item: coffee cup, kind: direct}
  - {instruction: approach the espresso cup, item: coffee cup, kind: direct}
  - {instruction: fly where I can get my morning caffeine, item: coffee cup, kind: indirect}
  - {instruction: take me to something hot to drink after a sleepless night, item: coffee cup, kind: indirect}
  - {instruction: go to the drink a barista pulls from a machine, item: coffee cup, kind: indirect}
  - {instruction: find what I would order at a cafe to wake up, item: coffee cup, kind: indirect}
  # rocket
  - {instruction: fly to the rocket, item: rocket, kind: direct}
  - {instruction: go to the rocket on the launch pad, item: rocket, kind: direct}
  - {instruction: approach the space rocket, item: rocket, kind: direct}
  - {instruction: head for the rocket ship and hold position, item: rocket, kind: direct}
  - {instruction: find the thing that launches satellites, item: rocket, kind: indirect}
  - {instruction: go to what carries payloads into orbit, item: rocket, kind: indirect}
  - {instruction: fly to the thing with the countdown and the huge engines, item: rocket, kind: indirect}
  - {instruction: take us to what lifts off from Cape Canaveral, item: rocket, kind: indirect}
  # astronaut
  - {instruction: fly to the astronaut, item: astronaut, kind: direct}
  - {instruction: go to the person in the spacesuit, item: astronaut, kind: direct}
  - {instruction: approach the astronaut portrait, item: astronaut, kind: direct}
  - {instruction: head over to the spaceman, item: astronaut, kind: direct}
  - {instruction: go to the person who has walked in space, item: astronaut, kind: indirect}
  - {instruction: fly to someone who trained at NASA to live on the space station, item: astronaut, kind: indirect}
  - {instruction: find the crew member of a space mission, item: astronaut, kind: indirect}
  - {instruction: take me to the one who floats in zero gravity for a living, item: astronaut, kind: indirect}
  # motorcycle
  - {instruction: fly to the motorcycle, item: motorcycle, kind: direct}
  - {instruction: go to the red motorbike, item: motorcycle, kind: direct}
  - {instruction: approach the motorcycle and stop in front of it, item: motorcycle, kind: direct}
  - {instruction: head over to the red bike, item: motorcycle, kind: direct}
  - {instruction: go to the two-wheeler with an engine, item: motorcycle, kind: indirect}
  - {instruction: fly to what a biker rides down the highway, item: motorcycle, kind: indirect}
  - {instruction: find the vehicle you ride wearing a leather jacket, item: motorcycle, kind: indirect}
  - {instruction: take me to something fast with handlebars and a throttle, item: motorcycle, kind: indirect}
  # camera
  - {instruction: fly to the camera, item: camera, kind: direct}
  - {instruction: go to the photographer with the camera, item: camera, kind: direct}
  - {instruction: approach the camera on the tripod, item: camera, kind: direct}
  - {instruction: head to the cameraman, item: camera, kind: direct}
  - {instruction: fly to the person taking pictures, item: camera, kind: indirect}
  - {instruction: go to what you would use to shoot a portrait, item: camera, kind: indirect}
  - {instruction: find the device with a lens and a shutter, item: camera, kind: indirect}
  - {instruction: take us to the guy framing a shot on three legs, item: camera, kind: indirect}
  # coins
  - {instruction: fly to the coins, item: coins, kind: direct}
  - {instruction: go to the old coins, item: coins, kind: direct}
  - {instruction: approach the coin collection, item: coins, kind: direct}
  - {instruction: head to the pile of coins, item: coins, kind: direct}
  - {instruction: fly to the loose change, item: coins, kind: indirect}
  - {instruction: go to what a numismatist collects, item: coins, kind: indirect}
  - {instruction: find the money you drop into a piggy bank, item: coins, kind: indirect}
  - {instruction: take me to something I could toss into a wishing fountain, item: coins, kind: indirect}
  # blue gift box
  - {instruction: fly to the blue gift box, item: blue gift box, kind: direct}
  - {instruction: go to the blue present, item: blue gift box, kind: direct}
  - {instruction: approach the gift box with the silver ribbon, item: blue gift box, kind: direct}
  - {instruction: head to the wrapped blue box, item: blue gift box, kind: direct}
  - {instruction: go to what I would hand someone on their birthday, item: blue gift box, kind: indirect}
  - {instruction: fly to the thing waiting under the Christmas tree, item: blue gift box, kind: indirect}
  - {instruction: find what you unwrap at a party, item: blue gift box, kind: indirect}
  - {instruction: take us to the surprise that is waiting to be opened, item: blue gift box, kind: indirect}
  # horse
  - {instruction: fly to the horse, item: horse, kind: direct}
  - {instruction: go to the horse silhouette, item: horse, kind: direct}
  - {instruction: approach the pony, item: horse, kind: direct}
  - {instruction: head to the stallion, item: horse, kind: direct}
  - {instruction: go to the animal that gallops, item: horse, kind: indirect}
  - {instruction: fly to what a jockey rides, item: horse, kind: indirect}
  - {instruction: find the animal that eats hay and wears shoes of iron, item: horse, kind: indirect}
  - {instruction: take me to the animal that pulls a carriage, item: horse, kind: indirect}
  # moon
  - {instruction: fly to the moon, item: moon, kind: direct}
  - {instruction: go to the picture of the moon surface, item: moon, kind: direct}
  - {instruction: approach the lunar surface, item: moon, kind: direct}
  - {instruction: head toward the moon craters, item: moon, kind: direct}
  - {instruction: go to Earth's natural satellite, item: moon, kind: indirect}
  - {instruction: fly to what the werewolf howls at, item: moon, kind: indirect}
  - {instruction: find where Apollo 11 landed, item: moon, kind: indirect}
  - {instruction: take us to the thing that pulls the tides, item: moon, kind: indirect}
