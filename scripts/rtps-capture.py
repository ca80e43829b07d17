#!/usr/bin/env python3
# RTPS datagrams on the loopback interface for SECONDS, counted by the set of
# submessages in each (DATA, HEARTBEAT, ACKNACK, GAP by writer: SPDPw, SEDPpubW,
# SEDPsubW, uWk a user writer with key; HBf / ANf: final flag set). Needs
# CAP_NET_RAW (root). Run it at high priority beside a graph, e.g.
#   nice -n -19 python3 scripts/rtps-capture.py 5
# (the README's "After RustDDS patch 22" capture: 5 s, 28 s after ftc launch).
import socket, struct, sys, time, collections
dur=float(sys.argv[1])
s=socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.ntohs(0x0003))
s.bind(('lo',0))
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 64<<20)
cnt=collections.Counter(); subs=collections.Counter(); n=0; by=0
t0=time.time()
BUILTIN={0x000100c2:'SPDPw',0x000003c2:'SEDPpubW',0x000004c2:'SEDPsubW',0x000200c2:'PMSGw',0x000002c2:'SEDPtopW',
 0x000100c7:'SPDPr',0x000003c7:'SEDPpubR',0x000004c7:'SEDPsubR',0x000200c7:'PMSGr',0x000002c7:'SEDPtopR'}
def ent(e):
    if e in BUILTIN: return BUILTIN[e]
    k=e&0xff
    return {0x02:'uW',0x03:'uWk',0x04:'uRk',0x07:'uR',0x00:'unk0'}.get(k,'e%02x'%k)
while time.time()-t0<dur:
    pkt,addr=s.recvfrom(70000)
    if addr[2]==socket.PACKET_OUTGOING: continue
    if len(pkt)<14+20+8+20: continue
    ip=pkt[14:]
    if ip[9]!=17: continue
    ihl=(ip[0]&15)*4
    udp=ip[ihl:]; dport=struct.unpack('!H',udp[2:4])[0]
    rt=udp[8:]
    if rt[:4]!=b'RTPS': continue
    n+=1; by+=len(rt)
    i=20; kinds=[]
    while i+4<=len(rt):
        sid=rt[i]; fl=rt[i+1]; le='<' if fl&1 else '>'
        ln=struct.unpack(le+'H',rt[i+2:i+4])[0]
        body=rt[i+4:i+4+ln] if ln else rt[i+4:]
        if sid in (0x15,0x16):
            w=struct.unpack('>I',body[8:12])[0]; kinds.append('DATA:'+ent(w))
        elif sid==0x07:
            w=struct.unpack('>I',body[4:8])[0]; kinds.append(('HBf:' if fl&2 else 'HB:')+ent(w))
        elif sid==0x06:
            w=struct.unpack('>I',body[4:8])[0]; kinds.append(('ANf:' if fl&2 else 'AN:')+ent(w))
        elif sid==0x08:
            w=struct.unpack('>I',body[4:8])[0]; kinds.append('GAP:'+ent(w))
        elif sid in (0x09,0x0e,0x0c): pass
        else: kinds.append('s%02x'%sid)
        if ln==0: break
        i+=4+ln
    cnt[' '.join(sorted(set(kinds)))]+=1
    for k in kinds: subs[k]+=1
el=time.time()-t0
print(f"{n} datagrams in {el:.1f}s = {n/el:.0f}/s, {by/el/1e6:.2f} MB/s")
for k,v in cnt.most_common(25): print(f"{v/el:9.0f}/s  {k}")
print('-- submessages')
for k,v in subs.most_common(20): print(f"{v/el:9.0f}/s  {k}")
