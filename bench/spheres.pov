// spheres.pov -- POV-Ray counterpart of scenes/spheres.json: a glass sphere
// (ior 1.5, Fresnel) in front of a mirror sphere and a red diffuse one, on a
// slightly reflective ground, two point lights, depth 8.
// Render: povray spheres.pov +W1920 +H1080 (bench/run.sh does).

#version 3.7;
#include "tessera.inc"

TGlobals(<0.03, 0.03, 0.03>, 8)
TCameraLookAt(<0.6, -8.2, 3.0>, <0, 0.2, 0.9>, THfov(35, 36))
TLight(<6.0, -1.5, 9.0>, <1.0, 0.95, 0.88>, 110)
TLight(<-7.0, -3.0, 5.0>, <0.6, 0.72, 1.0>, 70)

#macro M_ground() TMaterial(<0.5, 0.5, 0.52>, 0, 1000, 0.12, 0, 1.45, 0) #end
#macro M_mirror() TMaterial(<0.02, 0.02, 0.02>, 1, 800, 0.92, 0, 1.45, 0) #end
#macro M_glass() TMaterial(<0, 0, 0>, 1, 1200, 0, 1, 1.5, 0.95) #end
#macro M_red() TMaterial(<0.75, 0.12, 0.08>, 0.6, 80, 0, 0, 1.45, 0) #end

object { TPlane(120, 120) M_ground() }
sphere { <-1.6, 1.6, 1.0>, 1.0 M_mirror() }
sphere { <1.7, 1.5, 1.0>, 1.0 M_red() }
sphere { <0.05, -1.3, 0.9>, 0.9 M_glass() }
