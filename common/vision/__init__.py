"""Eye-in-hand vision: fiducial marker layouts (pure) and their OpenCV ArUco detection.

``common.vision.markers`` is pure (numpy only); ``common.vision.detect`` imports cv2. This
package file imports neither, so importing ``zenoh_teleop.common.vision`` stays free of OpenCV.
"""
