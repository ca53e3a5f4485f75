// mesh.pov -- POV-Ray counterpart of the scene `build/mkmesh -n N -o DIR/NAME`
// writes: a rock (displaced sphere, smooth normals) on a ground plane beside
// a mirror sphere, two point lights, depth 4.
//
// The rock itself comes from DIR/NAME.tmsh through bench/tmsh2pov, which
// writes an include file declaring it as Rock (a mesh2). bench/run.sh
// puts that file, named rock.inc, in a folder of its own per mesh and
// renders this one with `+L<that folder> Declare=Rock_Lift=L`, L being the
// rock's translate z in NAME.json (it depends on N: the rock is lifted so
// that it sinks 4% of its radius into the ground).

#version 3.7;
#include "tessera.inc"

#ifndef (Rock_Lift) #declare Rock_Lift = 1; #end
#include "rock.inc"

TGlobals(<0.03, 0.03, 0.035>, 4)
TCameraLookAt(<6.1, -4.7, 2.6>, <0.45, 0.3, 0.8>, THfov(40, 36))
TLight(<5.0, -6.0, 7.5>, <1.0, 0.9, 0.78>, 110)
TLight(<-7.0, -3.5, 6.0>, <0.55, 0.68, 1.0>, 40)

// rock specular_color [0.18, 0.17, 0.15]: POV-Ray's highlight is grey (0.167)
#macro M_rock() TMaterial(<0.56, 0.43, 0.32>, 0.167, 40, 0, 0, 1.45, 0) #end
#macro M_ground() TMaterial(<0.42, 0.43, 0.45>, 0, 1000, 0, 0, 1.45, 0) #end
#macro M_mirror() TMaterial(<0.02, 0.02, 0.02>, 0.8, 600, 0.9, 0, 1.45, 0) #end

object { TPlane(60, 60) M_ground() }
object { Rock M_rock() translate <0, 0, Rock_Lift> }
sphere { <1.05, 1.75, 0.7>, 0.7 M_mirror() }
