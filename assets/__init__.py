"""The product's shipped data: the ICT-FaceKit subset (MIT, see ICT-FaceKit-LICENSE.txt) and the demo faces."""
