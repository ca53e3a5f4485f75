// tessera.inc -- Tessera's lighting and material model, as far as POV-Ray 3.7
// can express it. Shared by the benchmark scenes in bench/*.pov, which are
// hand-written counterparts of Tessera's JSON scenes (see docs/BENCH.md for
// what still differs).
//
// Tessera is right-handed and Z-up; the scenes keep Tessera's coordinates
// unchanged and get the handedness back through the camera (TCamera*).

// (each scene file states #version 3.7 first)

// Linear light in and out, like Tessera's EXR. Ambient is the scene's
// render.ambient; POV-Ray adds it everywhere, Tessera only where no light
// reaches (the one modelling difference that changes pixels noticeably).
#macro TGlobals(Ambient, Depth)
  global_settings {
    assumed_gamma 1.0
    ambient_light rgb Ambient
    // Tessera's depth counts bounces after the camera ray; POV-Ray's
    // trace level 1 is the camera ray itself.
    max_trace_level Depth + 1
    // Tessera never drops a ray for contributing little: neither may POV-Ray.
    adc_bailout 0
  }
  background { rgb 0 }
#end

// A point light of Tessera's model: colour * energy / d^2. POV-Ray's
// fade_power 2 attenuates by 2 / (1 + (d / fade_distance)^2), which is
// 2 * fd^2 / d^2 within 0.1% once d > 30 * fd; scale the colour to undo it.
#declare T_Fade = 0.1;
#macro TLight(Pos, Col, Energy)
  light_source {
    Pos, rgb Col * Energy / (2 * T_Fade * T_Fade)
    fade_distance T_Fade
    fade_power 2
  }
#end

// Tessera's material: Lambert diffuse, Blinn-Phong specular (POV-Ray's
// `specular` is Blinn's half-vector term, exponent 1 / roughness), a fixed
// or Fresnel mirror share, and transmission through an ior.
// Ks is a grey level: POV-Ray's highlight takes the light's colour.
// Fresnel: Tessera uses Schlick's approximation, POV-Ray the full Fresnel
// equations (they agree within a few percent of reflectance).
#macro TMaterial(Kd, Ks, Hardness, Mirror, Fresnel, Ior, Transmission)
  texture {
    pigment { rgbt <Kd.red, Kd.green, Kd.blue, Transmission> }
    finish {
      ambient 1
      diffuse 1
      #if (Ks > 0) specular Ks roughness 1 / max(Hardness, 1) #end
      #if (Fresnel)
        reflection { 0, 1 fresnel on }
        conserve_energy
      #else
        #if (Mirror > 0) reflection { Mirror } #end
        #if (Transmission > 0) conserve_energy #end
      #end
    }
  }
  interior { ior Ior }
#end

// Tessera's camera aimed with look_at: horizontal field of view Hfov
// (degrees), Z up, right-handed (the negative right vector).
#macro TCameraLookAt(Pos, At, Hfov)
  camera {
    perspective
    location Pos
    right -x * image_width / image_height
    up y
    sky z
    angle Hfov
    look_at At
  }
#end

// Tessera's camera given by Blender Euler XYZ angles (radians): it looks
// down its local -Z with +Y up, R = Rz * Ry * Rx.
#macro TCameraEuler(Pos, Rot, Hfov)
  camera {
    perspective
    location 0
    direction -z
    right x * image_width / image_height
    up y
    angle Hfov
    rotate <Rot.x, 0, 0> * 180 / pi
    rotate <0, Rot.y, 0> * 180 / pi
    rotate <0, 0, Rot.z> * 180 / pi
    translate Pos
  }
#end

// Tessera's "plane": a W x H rectangle in the local XY plane, normal +Z.
#macro TPlane(W, H)
  polygon { 5, <-W/2, -H/2, 0>, <W/2, -H/2, 0>, <W/2, H/2, 0>,
               <-W/2, H/2, 0>, <-W/2, -H/2, 0> }
#end

// Horizontal field of view of a lens and sensor width (mm), in degrees.
#macro THfov(Lens, Sensor) (2 * atan(Sensor / (2 * Lens)) * 180 / pi) #end
