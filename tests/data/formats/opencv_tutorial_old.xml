<?xml version="1.0"?>
<opencv_storage>
<calibration_Time>"Thu Aug 22 14:03:11 2013"</calibration_Time>
<nrOfFrames>2</nrOfFrames>
<image_Width>640</image_Width>
<image_Height>480</image_Height>
<board_Width>9</board_Width>
<board_Height>6</board_Height>
<square_Size>25.</square_Size>
<FixAspectRatio>1.</FixAspectRatio>
<flagValue>2</flagValue>
<Camera_Matrix type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    5.3591573396163199e+02 0. 3.4228315473308373e+02 0.
    5.3591573396163199e+02 2.3557082909788173e+02 0. 0. 1.</data></Camera_Matrix>
<Distortion_Coefficients type_id="opencv-matrix">
  <rows>5</rows>
  <cols>1</cols>
  <dt>d</dt>
  <data>
    -2.6637260909660682e-01 -3.8588898922304653e-02
    1.7831947042852964e-03 -2.8122100441115472e-04
    2.3839153080878486e-01</data></Distortion_Coefficients>
<Avg_Reprojection_Error>3.9259098250953300e-01</Avg_Reprojection_Error>
<Per_View_Reprojection_Errors type_id="opencv-matrix">
  <rows>2</rows>
  <cols>1</cols>
  <dt>f</dt>
  <data>
    1.92965463e-01 1.18204820e+00</data></Per_View_Reprojection_Errors>
<Extrinsic_Parameters type_id="opencv-matrix">
  <rows>2</rows>
  <cols>6</cols>
  <dt>d</dt>
  <data>
    1.6680e-01 2.7399e-01 1.3064e-02 -7.9316e+01 -5.3984e+01 2.6925e+02
    4.1328e-01 6.4914e-01 -1.3371e+00 -4.3468e+01 8.2390e+01 3.0102e+02</data></Extrinsic_Parameters>
</opencv_storage>
