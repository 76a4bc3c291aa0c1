"""Multi-view photo-consistency of a clipgrasp synth scene: every test pixel is warped with its
ground-truth depth and pose into the two nearest train views (visible points only, bilinear
colour) and compared. Usage: python3 reproj_psnr.py <scene dir>. Needs numpy and Pillow."""
import json, numpy as np, sys
from PIL import Image
d=sys.argv[1]
s=json.load(open(f'{d}/scene.json'))
I=s['intrinsics']; W,H=I['width'],I['height']; f=I['fl_x']; cx,cy=I['cx'],I['cy']
def load(v):
    rgb=np.array(Image.open(f"{d}/{v['rgb']}")).astype(np.float64)/255
    dep=np.array(Image.open(f"{d}/{v['depth']}")).astype(np.float64)*1e-4
    return rgb,dep,np.array(v['transform_matrix'])
views=s['views']; data=[load(v) for v in views]
uu,vv=np.meshgrid(np.arange(W)+0.5,np.arange(H)+0.5)
def bil(img,x,y):
    x=x-0.5;y=y-0.5; x0=np.floor(x).astype(int); y0=np.floor(y).astype(int); fx=x-x0; fy=y-y0
    x0=np.clip(x0,0,W-2); y0=np.clip(y0,0,H-2)
    g=lambda a,b: img[b,a]
    if img.ndim==3: fx=fx[:,None]; fy=fy[:,None]
    return (g(x0,y0)*(1-fx)+g(x0+1,y0)*fx)*(1-fy)+(g(x0,y0+1)*(1-fx)+g(x0+1,y0+1)*fx)*fy
errs=[]; allsq=[]
for ti,v in enumerate(views):
    if v['split']!='test': continue
    rgb,dep,M=data[ti]
    m=dep>0
    # camera-space points (OpenGL)
    z=dep[m]; x=(uu[m]-cx)/f*z; y=-(vv[m]-cy)/f*z
    pc=np.stack([x,y,-z,np.ones_like(z)],1); pw=(M@pc.T).T
    ci=M[:3,3]
    # nearest 2 train views by centre distance
    cands=sorted([j for j,w in enumerate(views) if w['split']=='train'],key=lambda j: np.linalg.norm(data[j][2][:3,3]-ci))[:2]
    for j in cands:
        rgb2,dep2,M2=data[j]
        q=(np.linalg.inv(M2)@pw.T).T; zz=-q[:,2]; u2=q[:,0]/zz*f+cx; v2=-q[:,1]/zz*f+cy
        ok=(u2>1)&(u2<W-1)&(v2>1)&(v2<H-1)
        dz=np.full(len(z),1e9); dz[ok]=np.abs(bil(dep2,u2[ok],v2[ok])-zz[ok])
        vis=ok&(dz<0.002)
        c2=bil(rgb2,u2[vis],v2[vis]); c1=rgb[m][vis]
        sq=((c1-c2)**2).mean(1); allsq.append(sq)
        errs.append((ti,j,vis.mean(),10*np.log10(1/sq.mean())))
for e in errs: print("test %d <- train %d: %.0f%% visible, reprojection PSNR %.1f dB"%(e[0],e[1],100*e[2],e[3]))
sq=np.concatenate(allsq); print("overall reprojection PSNR %.2f dB over %d px"%(10*np.log10(1/sq.mean()),len(sq)))
